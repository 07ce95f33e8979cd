"""Time advantage.gae against CleanRL's backward loop, and advantage.bae against gae.

    python scripts/bench_advantage.py [--device cpu|cuda] [--dtype float32|float64]

Targets: gae at least 20x faster than the loop at T=256, N=64 on CPU;
bae with M=4 at most 1.25x the time of gae.
"""

import os
import sys
import timeit

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
from advantage import bae, gae  # noqa: E402


def loop_gae(rewards, values, dones, next_value, next_done, gamma, gae_lambda):
    """CleanRL's loop: T Python-level steps, vectorised over envs."""
    advantages = torch.zeros_like(rewards)
    lastgaelam = 0
    T = rewards.shape[0]
    for t in reversed(range(T)):
        if t == T - 1:
            nextnonterminal, nextvalues = 1.0 - next_done, next_value
        else:
            nextnonterminal, nextvalues = 1.0 - dones[t + 1], values[t + 1]
        delta = rewards[t] + gamma * nextvalues * nextnonterminal - values[t]
        advantages[t] = lastgaelam = delta + gamma * gae_lambda * nextnonterminal * lastgaelam
    return advantages


def seconds(fn, sync):
    def call():
        fn()
        sync()

    call()
    number = max(1, int(0.05 / max(timeit.timeit(call, number=1), 1e-7)))
    return min(timeit.repeat(call, number=number, repeat=7)) / number


def main():
    from plot import FlagParser  # scripts/ is on the path: it holds this script

    p = FlagParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cpu", help="torch device of the tensors (cpu or cuda)")
    p.add_argument("--dtype", default="float32", choices=("float32", "float64"), help="dtype of the tensors")
    args = p.parse_args()
    torch.set_num_threads(1)
    device, dtype = torch.device(args.device), getattr(torch, args.dtype)
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    print(f"device {device}, {args.dtype}, torch {torch.__version__}, 1 CPU thread")
    for T, N in [(256, 64), (2048, 1)]:
        g = torch.Generator().manual_seed(0)
        rewards = torch.randn(T, N, generator=g).to(device, dtype)
        dones = (torch.rand(T, N, generator=g) < 0.01).to(device, dtype)
        next_done = torch.zeros(N, device=device, dtype=dtype)
        values5 = torch.randn(5, T, N, generator=g).to(device, dtype)
        next5 = torch.randn(5, N, generator=g).to(device, dtype)
        common = (0.99, 0.95)
        t_loop = seconds(lambda: loop_gae(rewards, values5[0], dones, next5[0], next_done, *common), sync)
        t_gae = seconds(lambda: gae(rewards, values5[0], dones, next5[0], next_done, *common), sync)
        t_bae1 = seconds(lambda: bae(rewards, values5[:2], dones, next5[:2], next_done, *common), sync)
        t_bae4 = seconds(lambda: bae(rewards, values5, dones, next5, next_done, *common), sync)
        print(
            f"T={T:5d} N={N:3d}  loop {t_loop * 1e3:8.3f} ms  gae {t_gae * 1e3:7.3f} ms "
            f"({t_loop / t_gae:5.1f}x faster)  bae M=1 {t_bae1 / t_gae:4.2f}x gae  bae M=4 {t_bae4 / t_gae:4.2f}x gae"
        )


if __name__ == "__main__":
    main()
