"""How far BAE moved the advantages from GAE's over whole runs: the charts/bae_* diagnostics of BAE runs.

    python scripts/bae_diagnostics.py RUN [RUN ...] [--csv OUT.csv]

For each run folder (one logged by --method bae) it prints the mean over all updates of the value gap
(mean |V(f(s)) - V(s)|), the relative L2 distance of BAE's raw advantages from GAE's on the clean values,
their correlation and the share of steps whose sign differs, the distance over the first and the last 10%
of updates, and the value error sqrt(2 x value loss) for scale. A folder without the diagnostics is refused.
"""

import argparse
import csv
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from tensorboard_logs import read_scalars  # noqa: E402

TAGS = ("value_gap", "advantage_distance", "advantage_correlation", "advantage_sign_flips")


def run_summary(scalars):
    """{column: value} of one run's scalars ({tag: [(step, value), ...]})."""
    series = {name: np.array([v for _, v in scalars[f"charts/bae_{name}"]]) for name in TAGS}
    tenth = max(1, len(series["advantage_distance"]) // 10)
    value_loss = np.array([v for _, v in scalars["losses/value_loss"]])
    return {
        "updates": len(series["advantage_distance"]),
        **{name: float(values.mean()) for name, values in series.items()},
        "distance_first_10pct": float(series["advantage_distance"][:tenth].mean()),
        "distance_last_10pct": float(series["advantage_distance"][-tenth:].mean()),
        "value_error": float(np.sqrt(2 * value_loss).mean()),
    }


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="run folders of --method bae runs")
    p.add_argument("--csv", help="also write the table to this file")
    args = p.parse_args(argv)
    rows = []
    for run in args.runs:
        scalars = read_scalars(run)
        missing = [f"charts/bae_{name}" for name in TAGS if f"charts/bae_{name}" not in scalars]
        if missing:
            p.exit(2, f"bae_diagnostics.py: error: {run} has no {', '.join(missing)} (not a BAE run, or older)\n")
        rows.append({"run": os.path.basename(os.path.normpath(run)), **run_summary(scalars)})
    print(
        f"{'run':52s} {'updates':>7s} {'gap':>6s} {'dist':>6s} {'first':>6s} {'last':>6s} {'corr':>6s} "
        f"{'flips':>6s} {'v err':>6s}"
    )
    for r in rows:
        print(
            f"{r['run']:52s} {r['updates']:7d} {r['value_gap']:6.3f} {r['advantage_distance']:6.3f} "
            f"{r['distance_first_10pct']:6.3f} {r['distance_last_10pct']:6.3f} {r['advantage_correlation']:6.3f} "
            f"{r['advantage_sign_flips']:6.3f} {r['value_error']:6.3f}"
        )
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)


if __name__ == "__main__":
    main()
