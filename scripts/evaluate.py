"""Mean and std of the return of a model saved by ppo_continuous_bae.py or ppo_procgen_bae.py.

    python scripts/evaluate.py RUN/model.pt [--episodes 10] [--no-greedy] [--seed 0] [--uniform-random]
                               [--video OUT.mp4]

Takes a final model (--save-model) or a checkpoint; returns are raw
environment rewards, and no training code runs. --uniform-random evaluates a
uniformly random policy instead, on the model's environments and protocol: the
floor that a short training run should be read against.
- Continuous control: observations normalised with the statistics saved with
  the model, frozen; the policy's mean action (--no-greedy: sampled), clipped
  to the action space.
- Procgen: --episodes environments, one episode each, on the training levels
  and on the full level distribution; the argmax action (--no-greedy: sampled).
"""

import argparse
import contextlib
import io
import os
import sys

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import ppo_continuous_bae  # noqa: E402
import ppo_procgen_bae  # noqa: E402


def refused(message):
    """A bad model or flag: its line on stderr; the SystemExit (status 2) to raise."""
    print(f"evaluate.py: error: {message}", file=sys.stderr)
    return SystemExit(2)


def load_agent(agent, saved, path):
    """agent with the saved parameters; one error line where they do not fit it."""
    try:
        agent.load_state_dict(saved["agent"])
    except (TypeError, RuntimeError) as e:  # not a state dict; another network's
        raise SystemExit(f"evaluate.py: error: {path}'s agent does not fit its environment ({type(e).__name__})")
    return agent


def checked_arguments(train_args, path):
    """The training script of a model, its saved arguments put through that script's own checks (each value by
    its flag's range or choices, the environment id by the script's parser); one error line, before any
    environment is built, where they fail. A model of an older version may lack arguments added since, but
    not those its environments are made from."""
    env_id = train_args.get("env_id")
    script = ppo_procgen_bae if env_id in ppo_procgen_bae.GAMES else ppo_continuous_bae
    needed = ["env_id"] + (["num_levels", "start_level", "distribution_mode"] if script is ppo_procgen_bae else [])
    if missing := [name for name in needed if name not in train_args]:
        raise refused(f"{path}'s saved arguments have no {', '.join(missing)}")

    def fail(flag, why):
        return refused(f"{path}'s saved {flag} fails {script.PROG}'s checks: {why}")

    for action in script.build_parser()._actions:
        value = train_args.get(action.dest)
        if not action.option_strings or value is None:
            continue
        if action.choices is not None and value not in action.choices:
            raise fail(action.option_strings[0], f"{value!r} is not one of its choices")
        if isinstance(action.type, ppo_continuous_bae.Number):
            try:
                action.type(str(value))
            except argparse.ArgumentTypeError as e:
                raise fail(action.option_strings[0], str(e)) from None
    refusal = io.StringIO()
    try:
        with contextlib.redirect_stderr(refusal):
            script.parse_args(["--env-id", str(env_id)])
    except SystemExit:
        reason = refusal.getvalue().strip().split(": error: ", 1)[-1].removesuffix(" (see --help)")
        raise fail("--env-id", reason) from None
    return script


def evaluate_continuous(train_args, saved, args):
    obs_rms = saved.get("obs_rms")
    if not (isinstance(obs_rms, dict) and {"mean", "var"} <= obs_rms.keys()):
        raise SystemExit(f"evaluate.py: error: {args.model} holds no observation normalisation (obs_rms)")
    ppo_continuous_bae.register_envs()
    env = ppo_continuous_bae.make_env(train_args["env_id"])()
    for name in ("mean", "var"):
        if np.shape(obs_rms[name]) != env.observation_space.shape:
            raise refused(
                f"{args.model}'s observation {name} has shape {np.shape(obs_rms[name])}, "
                f"its environment's observations {env.observation_space.shape}"
            )
    agent = ppo_continuous_bae.Agent(int(np.prod(env.observation_space.shape)), int(np.prod(env.action_space.shape)))
    load_agent(agent, saved, args.model)
    low, high = env.action_space.low, env.action_space.high
    rng = np.random.default_rng(args.seed)

    @torch.inference_mode()
    def policy(obs):
        if args.uniform_random:
            return rng.uniform(low, high)
        x = torch.as_tensor(ppo_continuous_bae.normalize(obs, obs_rms["mean"], obs_rms["var"]))[None]
        return np.clip((agent.actor_mean(x) if args.greedy else agent.get_dist(x).sample())[0].numpy(), low, high)

    returns = []
    for episode in range(args.episodes):
        obs, _ = env.reset(seed=args.seed + episode)
        total, done = 0.0, False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(policy(obs))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    env.close()
    if args.video:  # the first episode again, on an environment that renders
        render_env = ppo_continuous_bae.make_render_env(train_args["env_id"])
        os.makedirs(os.path.dirname(os.path.abspath(args.video)), exist_ok=True)  # once the model is checked
        episode_return, frames = ppo_continuous_bae.record_episode(render_env, policy, args.video, args.seed)
        render_env.close()
        print(f"video: {args.video} ({frames} frames, return {episode_return:.1f})")
    return {train_args["env_id"]: returns}


def first_episode_returns(agent, envs, stochastic):
    """Each env's first episode, stepping all until every one has finished."""
    obs, _ = envs.reset()
    running, returns = np.zeros(envs.num_envs), np.full(envs.num_envs, np.nan)
    with torch.inference_mode():
        while np.isnan(returns).any():
            logits = agent(torch.as_tensor(obs))[0]
            action = torch.distributions.Categorical(logits=logits).sample() if stochastic else logits.argmax(-1)
            obs, reward, terminated, truncated, _ = envs.step(action.numpy())
            running += reward
            for i in np.flatnonzero((terminated | truncated) & np.isnan(returns)):
                returns[i] = running[i]
    envs.close()
    return list(returns)


class UniformPolicy(torch.nn.Module):
    """Equal logits for Procgen's 15 actions (sampled: uniformly random)."""

    def forward(self, obs):
        return torch.zeros(len(obs), 15), None


def evaluate_procgen(train_args, saved, args):
    if args.uniform_random:
        agent = UniformPolicy()
    else:
        agent = load_agent(ppo_procgen_bae.Agent(15).to(memory_format=torch.channels_last), saved, args.model)
    game, train = train_args["env_id"], argparse.Namespace(**train_args)
    levels = ppo_procgen_bae.ProcgenVectorEnv(args.episodes, train, train.num_levels, train.start_level, args.seed)
    everything = ppo_procgen_bae.ProcgenVectorEnv(args.episodes, train, 0, 0, args.seed)
    sample = not args.greedy or args.uniform_random  # equal logits: sampling is uniform, argmax is action 0
    if args.video:  # one episode on the training levels

        @torch.inference_mode()
        def policy(obs):
            logits = agent(torch.as_tensor(obs)[None])[0]
            return (torch.distributions.Categorical(logits=logits).sample() if sample else logits.argmax(-1)).item()

        ppo_procgen_bae.make_render_env(train, args.seed)
        os.makedirs(os.path.dirname(os.path.abspath(args.video)), exist_ok=True)  # once the model is checked
        episode_return, frames = ppo_procgen_bae.record_episode(
            ppo_procgen_bae.ProcgenRenderEnv(train, args.seed), policy, args.video, args.seed
        )
        print(f"video: {args.video} ({frames} frames, return {episode_return:.1f})")
    return {
        f"{game} train levels": first_episode_returns(agent, levels, sample),
        f"{game} all levels": first_episode_returns(agent, everything, sample),
    }


def build_parser():
    p = ppo_continuous_bae.OneLineErrorParser(prog="evaluate.py", description=__doc__.splitlines()[0])
    p.add_argument("model", help="model.pt or checkpoints/update_*.pt of a run")
    p.add_argument(
        "--episodes",
        type=ppo_continuous_bae.Number(int, "[1, 10000]"),
        default=10,
        help="episodes to average over (Procgen: that many environments, one episode each, on the "
        "training levels and on the full distribution) (default: 10)",
    )
    p.add_argument(
        "--greedy",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="the mean (continuous) or argmax (Procgen) action; --no-greedy samples from the policy, "
        "as ppo_procgen_bae.py's test returns do unless --eval-greedy (default: greedy)",
    )
    p.add_argument(
        "--seed",
        type=ppo_continuous_bae.Number(int, ppo_procgen_bae.SEED_RANGE),  # the narrower of the two scripts'
        default=0,
        help="seed of the evaluation episodes (default: 0)",
    )
    p.add_argument(
        "--video",
        default=None,
        metavar="OUT.mp4",
        help="also record an episode as a video: the first evaluation episode (continuous), or one on "
        "the training levels (Procgen)",
    )
    p.add_argument(
        "--uniform-random",
        action="store_true",
        help="evaluate a uniformly random policy on the model's environments instead of the model",
    )
    return p


def main(argv=None):
    p = build_parser()
    args = p.parse_args(argv)
    try:
        saved = ppo_continuous_bae.load_checkpoint(args.model)
        train_args = saved["args"]
    except ppo_continuous_bae.CheckpointError as e:
        p.exit(2, f"evaluate.py: error: {e}\n")
    script = checked_arguments(train_args, args.model)

    if args.video and (os.path.isdir(args.video) or args.video.endswith(os.sep)):
        p.exit(2, f"evaluate.py: error: --video {args.video} is a folder: give the video file's path (.mp4)\n")
    if args.video:
        os.environ.setdefault("MUJOCO_GL", "egl")  # headless DeepMind Control frames
    torch.manual_seed(args.seed)
    evaluate = evaluate_procgen if script is ppo_procgen_bae else evaluate_continuous
    for name, returns in evaluate(train_args, saved, args).items():
        actions = "uniformly random" if args.uniform_random else "greedy" if args.greedy else "sampled"
        print(
            f"{name}: return {np.mean(returns):.2f} +- {np.std(returns):.2f} over {len(returns)} "
            f"episode{'s' * (len(returns) > 1)} ({actions} actions)"
        )


if __name__ == "__main__":
    main()
