"""Time scripts/plot.py end to end against the plot.py of an earlier commit, and its log reader against
TensorBoard's EventAccumulator and against an earlier commit's reader, interleaved round by round.

    python scripts/bench_plot.py [RUNS_DIR] [--baseline-commit REF] [--reader-commit REF] [--rounds 3]
                                 [--reading-only] [--no-accumulator]

RUNS_DIR defaults to docs/results/2M; the readers read every run folder under it, at any depth. The
baselines are REF's scripts/plot.py and scripts/tensorboard_logs.py, taken with `git show` into a temporary
folder and run with this Python. Prints each round's seconds and the medians (the readers in CPU seconds,
plot.py in wall seconds). The targets: plot.py at least 10x faster than the baseline on docs/results/2M, and
the checked reader (record checksums) within 10% of the time of --reader-commit's, which read without them.
"""

import importlib.util
import logging
import os
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "scripts"))
from tensorboard_logs import read_scalars  # noqa: E402


def baseline_scripts(ref, folder):
    """REF's plot.py and tensorboard_logs.py written into folder; the path of its plot.py."""
    os.makedirs(folder, exist_ok=True)
    for name in ("plot.py", "tensorboard_logs.py"):
        text = subprocess.run(
            ["git", "-C", ROOT, "show", f"{ref}:scripts/{name}"], capture_output=True, text=True, check=True
        ).stdout
        with open(os.path.join(folder, name), "w") as f:
            f.write(text)
    return os.path.join(folder, "plot.py")


def seconds_of(command):
    start = time.perf_counter()
    subprocess.run(command, check=True, capture_output=True)
    return time.perf_counter() - start


def baseline_reader(ref, folder):
    """REF's read_scalars, imported from its tensorboard_logs.py written into folder."""
    baseline_scripts(ref, folder)
    spec = importlib.util.spec_from_file_location(
        "baseline_tensorboard_logs", os.path.join(folder, "tensorboard_logs.py")
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.read_scalars


def accumulator_read(run_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    accumulator = EventAccumulator(run_path, size_guidance={"scalars": 0})
    accumulator.Reload()
    return {tag: accumulator.Scalars(tag) for tag in accumulator.Tags()["scalars"]}


def reading_seconds(runs_dir, reader):
    """CPU seconds of this process to read every run folder (a folder holding event files) at any depth under
    runs_dir: the readers are single-threaded, and CPU time counts their work alone on a shared machine."""
    runs = sorted(folder for folder, _, files in os.walk(runs_dir) if any("tfevents" in name for name in files))
    start = time.process_time()
    for run in runs:
        reader(run)
    return time.process_time() - start


def report(name, rounds):
    print(f"{name:<34} median {statistics.median(rounds):7.2f} s   rounds: " + ", ".join(f"{r:.2f}" for r in rounds))


def main():
    from plot import FlagParser  # scripts/ is on the path: it holds this script

    p = FlagParser(description=__doc__.split("\n\n")[0].replace("\n", " "))
    p.add_argument(
        "runs_dir",
        nargs="?",
        default=os.path.join(ROOT, "docs", "results", "2M"),
        help="folder of run folders, at any depth",
    )
    p.add_argument("--baseline-commit", default="05294b7", help="commit whose plot.py is the baseline")
    p.add_argument(
        "--reader-commit", default="e9be5f4", help="commit whose event reader (no checksums) is the reader's baseline"
    )
    p.add_argument("--rounds", type=int, default=3, help="interleaved repetitions")
    p.add_argument("--reading-only", action="store_true", help="time only the log readers")
    p.add_argument("--no-accumulator", action="store_true", help="leave out EventAccumulator (minutes on docs/results)")
    args = p.parse_args()
    if args.rounds < 1:
        p.error("--rounds must be at least 1")
    if not os.path.isdir(args.runs_dir):
        p.error(f"{args.runs_dir} is not a folder")
    logging.getLogger("tensorboard").setLevel(logging.ERROR)
    times = {
        "reading: EventAccumulator": [],
        "reading: tensorboard_logs": [],
        f"reading: tensorboard_logs at {args.reader_commit}": [],
        f"plot.py at {args.baseline_commit}": [],
        "plot.py (this checkout)": [],
    }
    with tempfile.TemporaryDirectory() as tmp:
        baseline = None if args.reading_only else baseline_scripts(args.baseline_commit, os.path.join(tmp, "plot"))
        unchecked = baseline_reader(args.reader_commit, os.path.join(tmp, "reader"))
        for _ in range(args.rounds):
            if not args.no_accumulator:
                times["reading: EventAccumulator"].append(reading_seconds(args.runs_dir, accumulator_read))
            times["reading: tensorboard_logs"].append(reading_seconds(args.runs_dir, read_scalars))
            times[f"reading: tensorboard_logs at {args.reader_commit}"].append(
                reading_seconds(args.runs_dir, unchecked)
            )
            if baseline:
                for name, script in (
                    (f"plot.py at {args.baseline_commit}", baseline),
                    ("plot.py (this checkout)", os.path.join(ROOT, "scripts", "plot.py")),
                ):
                    times[name].append(
                        seconds_of([sys.executable, script, args.runs_dir, "--out", os.path.join(tmp, "out")])
                    )
    print(f"{args.runs_dir}: {args.rounds} interleaved rounds")
    for name, rounds in times.items():
        if rounds:
            report(name, rounds)
    second = statistics.median(times["reading: tensorboard_logs"])
    if not args.no_accumulator:
        print(f"reader speed-up: {statistics.median(times['reading: EventAccumulator']) / second:.1f}x")
    ratios = [
        c / u
        for c, u in zip(times["reading: tensorboard_logs"], times[f"reading: tensorboard_logs at {args.reader_commit}"])
    ]
    print(
        f"checked reader's time over {args.reader_commit}'s, round by round: median {statistics.median(ratios):.3f} "
        f"({', '.join(f'{r:.3f}' for r in ratios)})"
    )
    if not args.reading_only:
        old, new = (statistics.median(times[k]) for k in list(times)[2:])
        print(f"plot.py speed-up: {old / new:.1f}x")


if __name__ == "__main__":
    main()
