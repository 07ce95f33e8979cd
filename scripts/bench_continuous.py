"""SPS of the four methods of ppo_continuous_bae.py, side by side, with ratios to gae.

    python scripts/bench_continuous.py [--env-id ID] [--updates 3] [--rounds 2]

Each run is a fresh process at the default hyperparameters (1 env, 2048 steps,
10 epochs, 32 minibatches) for --updates updates; the methods are interleaved
--rounds times so that a slow spell of a shared machine hits them alike, and the
median SPS per method is reported. Targets: bae and rad at least 0.95x gae.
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
    args, extra = p.parse_known_args()
    sps = {m: [] for m in METHODS}
    with tempfile.TemporaryDirectory() as run_dir:
        for _ in range(args.rounds):
            for method in METHODS:
                sps[method].append(sps_of_run(args.env_id, method, args.updates, run_dir, extra))
    base = statistics.median(sps["gae"])
    alone = env_alone_sps(args.env_id)
    print(f"{args.env_id}, {args.updates} updates x 2048 steps, {args.rounds} rounds, median SPS")
    for method in METHODS:
        med = statistics.median(sps[method])
        print(f"  {method:5s} {med:7.0f} SPS  {med / base:5.2f}x gae   (runs: {', '.join(f'{s:.0f}' for s in sps[method])})")
    print(f"  environment alone (random actions): {alone:.0f} SPS; gae runs at {base / alone:.2f}x of it")


if __name__ == "__main__":
    main()
