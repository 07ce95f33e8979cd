"""SPS of the four methods of ppo_continuous_bae.py, side by side, with ratios to gae.

    python scripts/bench_continuous.py [--env-id ID] [--updates 3] [--rounds 2]

Each run is a fresh process at the default hyperparameters (1 env, 2048 steps,
10 epochs, 32 minibatches) for --updates updates; the methods are interleaved
--rounds times so that a slow spell of a shared machine hits them alike, and the
median SPS per method is reported. Each round also times a straightforward
CleanRL-style PPO loop on the same environment and network (`--reference`, in a
fresh process): gymnasium's per-env normalisation wrappers, actor and critic
with their log-probs on every step under no_grad, a Python GAE loop, plain Adam,
torch's default threads. Targets: bae and rad at least 0.95x gae, gae 1.5x the
reference.
"""

import argparse
import os
import statistics
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from tests.conftest import read_scalars  # noqa: E402

METHODS = ("gae", "bae", "rad", "drac")


def env_alone_sps(env_id, steps=3000):
    """The environment stepped with random actions, no wrappers, no agent."""
    import time

    import gymnasium as gym

    from ppo_continuous_bae import make_env, register_envs

    register_envs()
    env = make_env(env_id)()
    env.reset(seed=0)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(env.action_space.sample())
        if terminated or truncated:
            env.reset()
    return steps / (time.perf_counter() - start)


def reference_sps(env_id, updates):
    """SPS of a CleanRL-style PPO loop (same network and hyperparameters as the script's defaults)."""
    import time

    import gymnasium as gym
    import numpy as np
    import torch

    from ppo_continuous_bae import Agent, make_env, register_envs
    from scripts.bench_advantage import loop_gae

    register_envs()
    gamma, lam, num_steps, epochs, minibatch, clip_coef, ent_coef, lr = 0.99, 0.95, 2048, 10, 64, 0.2, 0.0, 3e-4

    def wrapped():
        env = gym.wrappers.ClipAction(gym.wrappers.RecordEpisodeStatistics(make_env(env_id)()))
        env = gym.wrappers.NormalizeObservation(env)
        env = gym.wrappers.TransformObservation(env, lambda o: np.clip(o, -10, 10), env.observation_space)
        env = gym.wrappers.NormalizeReward(env, gamma=gamma)
        return gym.wrappers.TransformReward(env, lambda r: np.clip(r, -10, 10))

    envs = gym.vector.SyncVectorEnv([wrapped], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    obs_dim, act_dim = envs.single_observation_space.shape[0], envs.single_action_space.shape[0]
    agent = Agent(obs_dim, act_dim)
    optimizer = torch.optim.Adam(agent.parameters(), lr=lr, eps=1e-5)
    obs = torch.zeros(num_steps, 1, obs_dim)
    actions = torch.zeros(num_steps, 1, act_dim)
    logprobs, rewards, dones, values = (torch.zeros(num_steps, 1) for _ in range(4))
    next_obs = torch.tensor(envs.reset(seed=0)[0], dtype=torch.float32)
    next_done = torch.zeros(1)
    start = time.perf_counter()
    for update in range(updates):
        optimizer.param_groups[0]["lr"] = lr * (1.0 - update / updates)
        for step in range(num_steps):
            obs[step], dones[step] = next_obs, next_done
            with torch.no_grad():
                dist = agent.get_dist(next_obs)
                action = dist.sample()
                logprobs[step], values[step] = dist.log_prob(action).sum(1), agent.get_value(next_obs)
            actions[step] = action
            next_obs_np, reward, terminated, truncated, _ = envs.step(action.numpy())
            rewards[step] = torch.tensor(reward, dtype=torch.float32)
            next_obs = torch.tensor(next_obs_np, dtype=torch.float32)
            next_done = torch.tensor(np.logical_or(terminated, truncated), dtype=torch.float32)
        with torch.no_grad():
            advantages = loop_gae(rewards, values, dones, agent.get_value(next_obs), next_done, gamma, lam)
            returns = advantages + values
        b_obs, b_actions = obs.reshape(-1, obs_dim), actions.reshape(-1, act_dim)
        b_logprobs, b_adv, b_returns, b_values = (x.reshape(-1) for x in (logprobs, advantages, returns, values))
        for _ in range(epochs):
            for idx in torch.randperm(num_steps).split(minibatch):
                dist = agent.get_dist(b_obs[idx])
                ratio = (dist.log_prob(b_actions[idx]).sum(1) - b_logprobs[idx]).exp()
                adv = (b_adv[idx] - b_adv[idx].mean()) / (b_adv[idx].std() + 1e-8)
                pg_loss = torch.max(-adv * ratio, -adv * ratio.clamp(1 - clip_coef, 1 + clip_coef)).mean()
                new_value = agent.get_value(b_obs[idx])
                clipped = b_values[idx] + (new_value - b_values[idx]).clamp(-clip_coef, clip_coef)
                v_loss = 0.5 * torch.max((new_value - b_returns[idx]) ** 2, (clipped - b_returns[idx]) ** 2).mean()
                loss = pg_loss - ent_coef * dist.entropy().sum(1).mean() + 0.5 * v_loss
                optimizer.zero_grad()
                loss.backward()
                torch.nn.utils.clip_grad_norm_(agent.parameters(), 0.5)
                optimizer.step()
    return num_steps * updates / (time.perf_counter() - start)


def sps_of_reference(env_id, updates):
    out = subprocess.run([sys.executable, __file__, "--reference", "--env-id", env_id, "--updates", str(updates)],
                         check=True, capture_output=True, text=True).stdout
    return float(out.rsplit("REFERENCE ", 1)[1])


def sps_of_run(env_id, method, updates, run_dir, extra):
    name = f"{method}-{len(os.listdir(run_dir))}"
    subprocess.run(
        [sys.executable, os.path.join(ROOT, "ppo_continuous_bae.py"), "--env-id", env_id, "--method", method,
         "--total-timesteps", str(2048 * updates), "--run-dir", run_dir, "--run-name", name, *extra],
        check=True, stdout=subprocess.DEVNULL,
    )
    return read_scalars(os.path.join(run_dir, name))["charts/SPS"][-1][1]


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env-id", default="dm_control/cartpole-three_poles-v0")
    p.add_argument("--updates", type=int, default=3, help="updates (of 2048 steps) per run")
    p.add_argument("--rounds", type=int, default=2, help="interleaved repetitions of the four methods")
    p.add_argument("--reference", action="store_true", help="time only the CleanRL-style loop, in this process")
    args, extra = p.parse_known_args()
    if args.reference:
        print(f"REFERENCE {reference_sps(args.env_id, args.updates)}")
        return
    sps = {m: [] for m in (*METHODS, "reference")}
    with tempfile.TemporaryDirectory() as run_dir:
        for _ in range(args.rounds):
            for method in METHODS:
                sps[method].append(sps_of_run(args.env_id, method, args.updates, run_dir, extra))
            sps["reference"].append(sps_of_reference(args.env_id, args.updates))
    base = statistics.median(sps["gae"])
    alone = env_alone_sps(args.env_id)
    print(f"{args.env_id}, {args.updates} updates x 2048 steps, {args.rounds} rounds, median SPS")
    for method in sps:
        med = statistics.median(sps[method])
        runs = ", ".join(f"{s:.0f}" for s in sps[method])
        print(f"  {method:9s} {med:7.0f} SPS  {med / base:5.2f}x gae   (runs: {runs})")
    print(f"  gae runs at {base / statistics.median(sps['reference']):.2f}x the CleanRL-style loop")
    print(f"  environment alone (random actions): {alone:.0f} SPS; gae runs at {base / alone:.2f}x of it")


if __name__ == "__main__":
    main()
