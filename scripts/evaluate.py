"""Mean and std of the return of a model saved by ppo_continuous_bae.py.

    python scripts/evaluate.py RUN/model.pt [--episodes 10] [--stochastic] [--seed 0]

Takes a final model (--save-model) or a checkpoint. Observations are
normalised with the statistics saved with the model, frozen; actions are the
policy's mean (--stochastic: sampled), clipped to the action space; returns
are raw environment rewards. No training code runs.
"""

import argparse
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from ppo_continuous_bae import Agent, make_env, register_envs  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("model", help="model.pt or checkpoints/update_*.pt of a run")
    p.add_argument("--episodes", type=int, default=10, help="episodes to average over")
    p.add_argument("--stochastic", action="store_true", help="sample actions instead of taking the mean")
    p.add_argument("--seed", type=int, default=0, help="seed of the evaluation episodes")
    args = p.parse_args()
    if args.episodes <= 0:
        p.exit(2, f"evaluate.py: error: --episodes must be positive, got {args.episodes}\n")
    try:
        saved = torch.load(args.model, map_location="cpu", weights_only=False)
        train_args, state, obs_rms = saved["args"], saved["agent"], saved["obs_rms"]
    except Exception as e:
        p.exit(2, f"evaluate.py: error: cannot read a model from {args.model} ({type(e).__name__})\n")

    torch.manual_seed(args.seed)
    register_envs()
    env = make_env(train_args["env_id"])()
    agent = Agent(int(np.prod(env.observation_space.shape)), int(np.prod(env.action_space.shape)))
    agent.load_state_dict(state)
    low, high = env.action_space.low, env.action_space.high
    returns = []
    with torch.inference_mode():
        for episode in range(args.episodes):
            obs, _ = env.reset(seed=args.seed + episode)
            total, done = 0.0, False
            while not done:
                normalised = np.clip((obs - obs_rms["mean"]) / np.sqrt(obs_rms["var"] + 1e-8), -10, 10)
                x = torch.as_tensor(normalised, dtype=torch.float32)[None]
                action = agent.sample_action(x) if args.stochastic else agent.actor_mean(x)
                obs, reward, terminated, truncated, _ = env.step(np.clip(action[0].numpy(), low, high))
                total += float(reward)
                done = terminated or truncated
            returns.append(total)
    env.close()
    print(f"{train_args['env_id']}: return {np.mean(returns):.2f} +- {np.std(returns):.2f} "
          f"over {args.episodes} episodes ({'sampled' if args.stochastic else 'mean'} actions)")


if __name__ == "__main__":
    main()
