"""Steady-state SPS of ppo_continuous_bae.py's four methods beside its environment alone.

    python scripts/bench_continuous.py [--env-ids ID [ID ...]] [--updates 4] [--rounds 3]
                                       [--baseline-script PATH] [-- extra flags for the script]

Every measurement is a fresh process at the default hyperparameters (1 env,
2048 steps, 10 epochs, 32 minibatches), and one round runs them all in turn, so
that a slow spell of a shared machine hits them alike; the median over
--rounds is reported. Rows:
- environment only: the script's own make_vector_env (normalisation included)
  stepped with random actions drawn in advance, no agent;
- gae, bae, rad, drac: training for --updates updates; steady-state SPS is
  timed from the end of the first update to the end of the last (so any
  compilation is left out), and "start" is the time from launch to the end of
  the first update (imports, environment, compilation, one update);
- reference: a straightforward CleanRL-style PPO loop on the same environment
  and network, in this file: gymnasium's per-env normalisation wrappers, actor
  and critic with their log-probs on every step under no_grad, a Python GAE
  loop, plain Adam, torch's default threads;
- --baseline-script: `--method gae` of another copy of the script (e.g. an
  earlier commit's, to show before and after side by side).
--minibatch-steps times only the update instead: one epoch of 32 minibatch
steps on the environment's shapes, eager against compiled, interleaved,
reported per 320 steps (one update at the defaults).
Targets: gae at least 0.70 of the environment
alone on Cartpole Three Poles and 0.80 on HalfCheetah; bae >= 0.97x gae,
rad >= 0.95x.
"""

import os
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from scripts.tensorboard_logs import training_methods  # noqa: E402

METHODS = training_methods()
ENV_IDS = ("dm_control/cartpole-three_poles-v0", "HalfCheetahBulletEnv-v0")
STEPS_PER_UPDATE = 2048


def env_only_sps(env_id, updates):
    """The script's environment stack stepped with random actions drawn beforehand."""
    import numpy as np

    from ppo_continuous_bae import make_vector_env, register_envs

    register_envs()
    envs = make_vector_env(env_id, 1, 0.99)
    space = envs.single_action_space
    actions = np.random.default_rng(0).uniform(space.low, space.high, (STEPS_PER_UPDATE * updates, 1, space.shape[0]))
    envs.reset(seed=0)
    for action in actions[:STEPS_PER_UPDATE]:  # as the training runs, the first update's worth is not timed
        envs.step(action)
    start = time.perf_counter()
    for action in actions[STEPS_PER_UPDATE:]:
        envs.step(action)
    return STEPS_PER_UPDATE * (updates - 1) / (time.perf_counter() - start)


def reference_sps(env_id, updates):
    """Steady-state SPS of a CleanRL-style PPO loop (the script's network and default hyperparameters)."""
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
    for update in range(updates):
        if update == 1:
            start = time.perf_counter()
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
    return num_steps * (updates - 1) / (time.perf_counter() - start)


def time_minibatch_steps(env_id, rounds):
    """Seconds per 320 minibatch steps (one default update) of the script's step, eager and compiled."""
    import gymnasium as gym
    import torch

    import ppo_continuous_bae as script

    script.register_envs()
    env = script.make_env(env_id)()
    obs_dim, act_dim = gym.spaces.flatdim(env.observation_space), gym.spaces.flatdim(env.action_space)
    env.close()
    torch.set_num_threads(1)
    args = script.parse_args(["--env-id", env_id, "--method", "gae"])
    torch.manual_seed(0)
    n = args.batch_size
    batch = {
        "obs": torch.randn(n, obs_dim),
        "actions": torch.randn(n, act_dim),
        "logprobs": torch.randn(n) - act_dim,
        "advantages": torch.randn(n),
        "returns": torch.randn(n),
        "values": torch.randn(n),
    }
    steps = {"eager": script.minibatch_step, "compiled": script.compile_minibatch_step(torch.device("cpu"))}
    agents = {name: script.Agent(obs_dim, act_dim) for name in steps}
    states = {name: script.new_adam_state(agent) for name, agent in agents.items()}
    learning_rate = torch.tensor(args.learning_rate)

    def epoch(name):
        start = time.perf_counter()
        order = torch.randperm(n)
        for first in range(0, n, args.minibatch_size):
            stats = steps[name](
                agents[name], states[name], learning_rate, batch, order[first : first + args.minibatch_size], args
            )
            torch.isfinite(stats["loss"]).item()  # the script's per-step check
        return (time.perf_counter() - start) * 320 / args.num_minibatches

    for name in steps:
        epoch(name)  # compiles
    times = {name: [] for name in steps}
    for _ in range(rounds):
        for name in steps:
            times[name].append(epoch(name))
    return times


def sps_in_subprocess(mode, env_id, updates):
    out = subprocess.run(
        [sys.executable, __file__, mode, "--env-ids", env_id, "--updates", str(updates)],
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    return float(out.rsplit("SPS ", 1)[1]), None


def sps_of_run(script, env_id, method, updates, run_dir, extra):
    """(steady-state SPS, seconds from launch to the end of the first update) of one training run."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    name = f"{method}-{len(os.listdir(run_dir))}"
    launched = time.time()
    subprocess.run(
        [
            sys.executable,
            script,
            "--env-id",
            env_id,
            "--method",
            method,
            "--total-timesteps",
            str(STEPS_PER_UPDATE * updates),
            "--run-dir",
            run_dir,
            "--run-name",
            name,
            *extra,
        ],
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    accumulator = EventAccumulator(os.path.join(run_dir, name), size_guidance={"scalars": 0})
    accumulator.Reload()
    events = accumulator.Scalars("charts/SPS")
    steady = (events[-1].step - events[0].step) / (events[-1].wall_time - events[0].wall_time)
    return steady, events[0].wall_time - launched


def main():
    from plot import FlagParser  # scripts/ is on the path: it holds this script

    p = FlagParser(description=__doc__.splitlines()[0])
    p.add_argument("--env-ids", nargs="+", default=list(ENV_IDS), help="environments, one table each")
    p.add_argument("--updates", type=int, default=4, help="updates (of 2048 steps) per run; the first is not timed")
    p.add_argument("--rounds", type=int, default=3, help="interleaved repetitions of every row")
    p.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS, help="methods to time")
    p.add_argument(
        "--baseline-script",
        default=None,
        help="another copy of ppo_continuous_bae.py whose --method gae is timed alongside",
    )
    p.add_argument("--env-only", action="store_true", help="time only the environment stack, in this process")
    p.add_argument("--reference", action="store_true", help="time only the CleanRL-style loop, in this process")
    p.add_argument(
        "--minibatch-steps", action="store_true", help="time only the update's minibatch steps, eager against compiled"
    )
    args, extra = p.parse_known_args()
    if args.updates < 2 or args.rounds < 1:
        p.error("--updates must be at least 2 and --rounds at least 1")
    if args.env_only or args.reference:
        sps = (env_only_sps if args.env_only else reference_sps)(args.env_ids[0], args.updates)
        print(f"SPS {sps}")
        return
    if args.minibatch_steps:
        for env_id in args.env_ids:
            times = time_minibatch_steps(env_id, args.rounds)
            print(f"{env_id}: 320 minibatch steps, median of {args.rounds} interleaved rounds")
            for name, measured in times.items():
                runs = ", ".join(f"{t * 1000:.0f}" for t in measured)
                print(f"  {name:9s} {statistics.median(measured) * 1000:6.1f} ms   ({runs})")
        return
    if extra and extra[0] == "--":
        extra = extra[1:]
    import ppo_continuous_bae

    ppo_continuous_bae.parse_args(["--env-id", args.env_ids[0], *extra])  # the extra flags, checked before any run
    rows = {"environment only": lambda env_id, _: sps_in_subprocess("--env-only", env_id, args.updates)}
    script = os.path.join(ROOT, "ppo_continuous_bae.py")
    for method in args.methods:
        rows[method] = lambda env_id, run_dir, m=method: sps_of_run(script, env_id, m, args.updates, run_dir, extra)
    if args.baseline_script:
        rows["gae (baseline)"] = lambda env_id, run_dir: sps_of_run(
            os.path.abspath(args.baseline_script), env_id, "gae", args.updates, run_dir, []
        )
    rows["reference"] = lambda env_id, _: sps_in_subprocess("--reference", env_id, args.updates)

    for env_id in args.env_ids:
        results = {row: [] for row in rows}
        with tempfile.TemporaryDirectory() as run_dir:
            for _ in range(args.rounds):
                for row, measure in rows.items():
                    results[row].append(measure(env_id, run_dir))
        alone = statistics.median(sps for sps, _ in results["environment only"])
        gae = statistics.median(sps for sps, _ in results["gae"]) if "gae" in results else None
        print(
            f"{env_id}: {args.updates} updates x {STEPS_PER_UPDATE} steps per run (the first not timed), "
            f"{args.rounds} rounds, median steady-state SPS"
        )
        print(f"  {'row':18s} {'SPS':>7s} {'x env':>6s} {'x gae':>6s} {'start s':>8s}   runs")
        for row, measured in results.items():
            sps = statistics.median(s for s, _ in measured)
            starts = [start for _, start in measured if start is not None]
            start = f"{statistics.median(starts):8.1f}" if starts else f"{'':8s}"
            vs_gae = f"{sps / gae:6.2f}" if gae else f"{'':6s}"
            runs = ", ".join(f"{s:.0f}" for s, _ in measured)
            print(f"  {row:18s} {sps:7.0f} {sps / alone:6.2f} {vs_gae} {start}   ({runs})")
        sys.stdout.flush()


if __name__ == "__main__":
    main()
