"""Time of BAE's augmented value pass over one paper-shape Procgen rollout, per chunk size.

    python scripts/bench_value_pass.py [--chunks 64 128 512 2048] [--rounds 2] [--no-bf16] [--threads N]

The pass of ppo_procgen_bae.py after the rollout: (T + 1) N = 257 x 64 uint8
images, Cutout Color, then the IMPALA-CNN forward under inference_mode, in
chunks of --bae-chunk images. The chunk sizes are interleaved --rounds times and
the median time of each is reported. The script's default --bae-chunk is 128 on
a CPU and 2048 on CUDA.
"""

import argparse
import os
import statistics
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import augmentations  # noqa: E402
from ppo_procgen_bae import Agent  # noqa: E402


def value_pass_seconds(agent, images, chunk, augment, generator, bf16):
    device = images.device
    start = time.perf_counter()
    with torch.inference_mode():
        values = torch.zeros(len(images), device=device)
        for i in range(0, len(images), chunk):
            with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
                values[i : i + chunk] = agent(augment(images[i : i + chunk], generator))[1]
        values.sum().item()  # waits for the device
    return time.perf_counter() - start


def main():
    from plot import FlagParser  # scripts/ is on the path: it holds this script

    p = FlagParser(description=__doc__.splitlines()[0])
    p.add_argument("--chunks", type=int, nargs="+", default=[64, 128, 512, 2048], help="chunk sizes to time")
    p.add_argument("--rounds", type=int, default=2, help="interleaved repetitions (median time)")
    p.add_argument("--bf16", action=argparse.BooleanOptionalAction, default=True, help="bfloat16 autocast")
    p.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's choice)")
    p.add_argument("--cuda", action=argparse.BooleanOptionalAction, default=True, help="use CUDA when available")
    args = p.parse_args()
    if args.rounds <= 0 or min(args.chunks) <= 0:
        p.error("--rounds and --chunks must be positive")
    if args.threads is not None:
        torch.set_num_threads(args.threads)
    device = torch.device("cuda" if args.cuda and torch.cuda.is_available() else "cpu")
    agent = Agent(15).to(device, memory_format=torch.channels_last)
    generator = torch.Generator(device=device).manual_seed(0)
    images = torch.randint(0, 256, (257 * 64, 64, 64, 3), dtype=torch.uint8, device=device, generator=generator)
    augment = augmentations.make("cutout_color", "image")
    value_pass_seconds(agent, images[:256], 128, augment, generator, args.bf16)  # warm-up
    times = {chunk: [] for chunk in args.chunks}
    for _ in range(args.rounds):
        for chunk in args.chunks:
            times[chunk].append(value_pass_seconds(agent, images, chunk, augment, generator, args.bf16))
    best = min(statistics.median(t) for t in times.values())
    print(
        f"{len(images)} images, {device.type}, {'bf16' if args.bf16 else 'float32'}, "
        f"{torch.get_num_threads()} threads, median of {args.rounds} rounds"
    )
    for chunk, t in times.items():
        runs = ", ".join(f"{x:.2f}" for x in t)
        print(
            f"  chunk {chunk:5d}  {statistics.median(t):6.2f} s  {statistics.median(t) / best:4.2f}x the fastest"
            f"   (runs: {runs})"
        )


if __name__ == "__main__":
    main()
