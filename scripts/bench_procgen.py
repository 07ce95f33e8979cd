"""SPS and peak memory of ppo_procgen_bae.py per method, float32 and bf16, side by side.

    python scripts/bench_procgen.py [--updates 1] [--rounds 1] [--methods gae bae rad drac] [-- extra flags]

Runs each (method, precision) in a fresh process at the paper's rollout shape
(64 envs x 256 steps, 8 minibatches, 3 epochs) for --updates updates and reports
the final SPS, peak resident memory, and ratios to gae at the same precision and
of bf16 to float32. With --rounds R the whole grid runs R times, interleaved, and
the median SPS (and the largest peak) of each cell is reported. Targets on CPU: bae >= 0.85x gae, rad >= 0.95x gae,
bf16 >= 1.6x float32, peak memory <= 2 GB.

--optimizer-step times only the IMPALA CNN's gradient clipping and Adam step,
torch's defaults against fused Adam and foreach clipping, interleaved.

--cnn-pass times only the IMPALA CNN's forward and backward on --images images
(one thread), float32 and bf16 autocast, with its GFLOP/s as a share of this
machine's own matmul in that precision (2048x2048, smaller where one product
takes over a second): a minute's answer to whether --bf16 pays here (it is
emulated, and slower, on a CPU without native bfloat16) and how far the CNN is
from the CPU's limit. With --baseline CHECKOUT another checkout's CNN is timed
too, each in its own process, rounds interleaved, and the speed-up printed;
each round counts the fastest of --passes passes.
Every mode first prints the CPU and whether it has native bf16.
"""

import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
from scripts.tensorboard_logs import training_methods  # noqa: E402

METHODS = training_methods()


def child(flags):
    """Run one training in this process, then print its SPS and peak RSS as JSON."""
    import ppo_procgen_bae
    from scripts.tensorboard_logs import read_scalars

    run_dir = tempfile.mkdtemp()
    ppo_procgen_bae.main([*flags, "--run-dir", run_dir, "--run-name", "bench"])
    sps = read_scalars(os.path.join(run_dir, "bench"))["charts/SPS"][-1][1]
    peak_gb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20  # KiB on Linux
    print("RESULT " + json.dumps({"sps": sps, "peak_gb": peak_gb}))


def time_optimizer_steps(rounds, steps=200):
    """Median ms per clip_grad_norm_ + Adam step on the IMPALA CNN's parameters, per variant."""
    import time

    import torch

    import ppo_procgen_bae

    torch.manual_seed(0)
    variants = {"default": ({}, {}), "fused Adam, foreach clip": ({"fused": True}, {"foreach": True})}
    agents = {name: ppo_procgen_bae.Agent(15) for name in variants}
    optimizers = {
        name: torch.optim.Adam(agents[name].parameters(), lr=5e-4, eps=1e-5, **adam)
        for name, (adam, _) in variants.items()
    }
    for agent in agents.values():
        for param in agent.parameters():
            param.grad = torch.randn_like(param)
    times = {name: [] for name in variants}
    for _ in range(rounds + 1):  # the first round warms up
        for name, (_, clip) in variants.items():
            start = time.perf_counter()
            for _ in range(steps):
                torch.nn.utils.clip_grad_norm_(agents[name].parameters(), 0.5, **clip)
                optimizers[name].step()
            times[name].append((time.perf_counter() - start) / steps * 1000)
    return {name: statistics.median(t[1:]) for name, t in times.items()}


def cnn_child(code, precisions, images, passes):
    """In a fresh process: images/s of checkout `code`'s IMPALA CNN forward and backward (policy and value heads),
    per precision, after the memory setup its training does on a CPU: the fastest of `passes` passes after one
    warm-up pass (the least disturbed by other work on the machine); printed as JSON."""
    import time

    import torch

    sys.path.insert(0, code)
    import ppo_procgen_bae

    if hasattr(ppo_procgen_bae, "keep_freed_memory"):
        ppo_procgen_bae.keep_freed_memory()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    agent = ppo_procgen_bae.Agent(15).to(memory_format=torch.channels_last)
    batch = torch.randint(0, 256, (images, 64, 64, 3), dtype=torch.uint8)
    rates = {precision: [] for precision in precisions}
    for _ in range(1 + passes):  # the first pass warms up
        for precision in precisions:
            start = time.perf_counter()
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=precision == "bf16"):
                logits, value = agent(batch)
                loss = logits.float().logsumexp(-1).mean() + value.float().square().mean()
            loss.backward()
            rates[precision].append(images / (time.perf_counter() - start))
    print("RESULT " + json.dumps({precision: [max(r[1:])] for precision, r in rates.items()}))


def cnn_forward_flop():
    """FLOP of one image's forward pass through the IMPALA CNN's convolutions and linear layers (2 per MAC)."""
    import torch

    import ppo_procgen_bae

    agent, flop = ppo_procgen_bae.Agent(15), []

    def count(layer, inputs, output):
        kernel = layer.weight[0].numel()  # in_channels x kernel height x width, or in_features
        flop.append(2 * kernel * output.numel())

    for layer in agent.modules():
        if isinstance(layer, (torch.nn.Conv2d, torch.nn.Linear)):
            layer.register_forward_hook(count)
    with torch.no_grad():
        agent(torch.zeros((1, 64, 64, 3), dtype=torch.uint8))
    return sum(flop)


def matmul_gflops(precision, repeats=5):
    """(GFLOP/s, size): the machine's one-thread speed on a size x size matmul in `precision`, median of
    `repeats`; 2048 unless one product of a smaller size already takes over a second (emulated bf16)."""
    import time

    import torch

    torch.set_num_threads(1)
    dtype = torch.bfloat16 if precision == "bf16" else torch.float32
    for size in (256, 512, 1024, 2048):
        a, b = torch.randn(size, size, dtype=dtype), torch.randn(size, size, dtype=dtype)
        start = time.perf_counter()
        a @ b
        if time.perf_counter() - start > 1.0:
            break
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - start)
    return 2 * size**3 / statistics.median(times) / 1e9, size


def cnn_pass(args):
    """The CNN's images/s, GFLOP/s and share of the matmul limit per precision, for this checkout and, with
    --baseline, for another one, their processes interleaved round by round."""
    codes = {"this checkout": ROOT} | ({"baseline": os.path.abspath(args.baseline)} if args.baseline else {})
    rates = {(name, p): [] for name in codes for p in args.precisions}
    for _ in range(args.rounds):
        for name, code in codes.items():
            flags = [code, ",".join(args.precisions), str(args.images), str(args.passes)]
            out = subprocess.run(
                [sys.executable, __file__, "--cnn-child", *flags], check=True, capture_output=True, text=True
            ).stdout
            for precision, r in json.loads(out.rsplit("RESULT ", 1)[1]).items():
                rates[name, precision] += r
    gflop = 3 * cnn_forward_flop() / 1e9  # forward and backward: about 3x the forward (two products per layer)
    limits = {p: matmul_gflops(p) for p in args.precisions}
    print(
        f"IMPALA CNN: {gflop / 3 * 1e3:.1f} MFLOP forward per image; one thread, {args.images} images per pass; "
        f"per round the fastest of {args.passes} passes, the median of the rounds"
    )
    for precision in args.precisions:
        limit, size = limits[precision]
        print(f"{precision}: {size}x{size} matmul {limit:.1f} GFLOP/s")
        for name in codes:
            rate = statistics.median(rates[name, precision])
            runs = ", ".join(f"{r:.0f}" for r in rates[name, precision])
            print(
                f"  {name:13s} {rate:6.1f} images/s ({runs}), {rate * gflop:5.1f} GFLOP/s, "
                f"{rate * gflop / limit:.2f} of the matmul's"
            )
        if args.baseline:
            new, old = (statistics.median(rates[name, precision]) for name in codes)
            print(f"  this checkout / baseline: {new / old:.2f}x")
    if {"float32", "bf16"} <= set(args.precisions):
        bf16, fp32 = (statistics.median(rates["this checkout", p]) for p in ("bf16", "float32"))
        print(f"bf16 / float32 (this checkout): {bf16 / fp32:.2f}x")


def cpu_line():
    import platform

    import torch

    model = platform.processor() or platform.machine()
    if os.path.exists("/proc/cpuinfo"):
        with open("/proc/cpuinfo") as f:
            model = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), model)
    return (
        f"CPU: {model}; torch capability {torch.backends.cpu.get_cpu_capability()}; "
        f"native bf16: {torch.ops.mkldnn._is_mkldnn_bf16_supported()}"
    )


def main():
    if sys.argv[1:2] == ["--child"]:
        return child(sys.argv[2:])
    if sys.argv[1:2] == ["--cnn-child"]:
        code, precisions, images, passes = sys.argv[2:6]
        return cnn_child(code, precisions.split(","), int(images), int(passes))
    from plot import FlagParser  # scripts/ is on the path: it holds this script

    p = FlagParser(description=__doc__.splitlines()[0])
    p.add_argument("--updates", type=int, default=1, help="updates (of 64 x 256 steps) per run")
    p.add_argument(
        "--methods",
        nargs="+",
        default=list(METHODS),
        choices=METHODS,
        help="methods to time",
    )
    p.add_argument(
        "--precisions",
        nargs="+",
        default=["float32", "bf16"],
        choices=["float32", "bf16"],
        help="precisions to time (bf16: --bf16 autocast)",
    )
    p.add_argument("--rounds", type=int, default=1, help="interleaved repetitions of the grid (median SPS)")
    p.add_argument(
        "--optimizer-step",
        action="store_true",
        help="time only gradient clipping and the Adam step, torch's defaults against fused/foreach",
    )
    p.add_argument(
        "--cnn-pass",
        action="store_true",
        help="time only the CNN's forward and backward per precision, with its share of the matmul's GFLOP/s",
    )
    p.add_argument(
        "--images", type=int, default=512, help="--cnn-pass: images per forward and backward (the update's chunk)"
    )
    p.add_argument("--passes", type=int, default=3, help="--cnn-pass: timed passes per round (the fastest counts)")
    p.add_argument("--baseline", metavar="CHECKOUT", help="--cnn-pass: also time this checkout's CNN, interleaved")
    args, extra = p.parse_known_args()
    if min(args.rounds, args.updates, args.images, args.passes) <= 0:
        p.error("--rounds, --updates, --images and --passes must be positive")
    extra = [f for f in extra if f != "--"]
    import ppo_procgen_bae

    ppo_procgen_bae.parse_args(["--method", args.methods[0], *extra])  # the extra flags, checked before any run
    print(cpu_line(), flush=True)
    if args.baseline and not os.path.isfile(os.path.join(args.baseline, "ppo_procgen_bae.py")):
        p.error(f"--baseline {args.baseline}: no ppo_procgen_bae.py there")
    if args.cnn_pass:
        return cnn_pass(args)
    if args.optimizer_step:
        for name, ms in time_optimizer_steps(args.rounds).items():
            print(f"{name:26s} {ms:6.2f} ms per step (clip + Adam, median of {args.rounds} interleaved rounds)")
        return
    batch = 64 * 256
    runs = {}
    for _ in range(args.rounds):
        for precision in args.precisions:
            for method in args.methods:
                flags = [
                    "--method",
                    method,
                    "--total-timesteps",
                    str(batch * args.updates),
                    "--eval-steps",
                    "1",
                    "--bf16" if precision == "bf16" else "--no-bf16",
                    *extra,
                ]
                out = subprocess.run(
                    [sys.executable, __file__, "--child", *flags], check=True, capture_output=True, text=True
                ).stdout
                r = json.loads(out.rsplit("RESULT ", 1)[1])
                runs.setdefault((method, precision), []).append(r)
                print(f"{method:5s} {precision:8s} {r['sps']:7.0f} SPS  peak {r['peak_gb']:.2f} GB", flush=True)
    results = {
        key: {"sps": statistics.median(r["sps"] for r in rs), "peak_gb": max(r["peak_gb"] for r in rs)}
        for key, rs in runs.items()
    }
    if args.rounds > 1:
        print("\nmedian of the rounds")
        for (method, precision), r in results.items():
            print(f"{method:5s} {precision:8s} {r['sps']:7.0f} SPS  peak {r['peak_gb']:.2f} GB")
    print("\nratios (same precision, to gae; bf16 to float32, same method)")
    for precision in args.precisions:
        for method in args.methods:
            line = f"  {method:5s} {precision:8s}"
            if "gae" in args.methods:
                line += f"  {results[method, precision]['sps'] / results['gae', precision]['sps']:5.2f}x gae"
            if precision == "bf16" and "float32" in args.precisions:
                line += f"  {results[method, 'bf16']['sps'] / results[method, 'float32']['sps']:5.2f}x float32"
            print(line)


if __name__ == "__main__":
    main()
