"""How far BAE moved the advantages from GAE's over whole runs: the charts/bae_* diagnostics of BAE runs.

    python scripts/bae_diagnostics.py RUN [RUN ...] [--csv OUT.csv] [--figure OUT.png]
        [--comparison COMPARISON.csv --dose-figure OUT.png --dose-csv OUT.csv]

For each run folder (one logged by --method bae) it prints the mean over all updates of the value gap
(mean |V(f(s)) - V(s)|), the relative L2 distance of BAE's raw advantages from GAE's on the clean values,
their correlation and the share of steps whose sign differs, the distance over the first and the last 10%
of updates, its root mean square over all updates (squares add over independent parts of the change), the
value error sqrt(2 x value loss) for scale, and the final return (the mean of the last 10% of its episodes,
as plot.py's). A GAE run (<env>__gae__<seed>) is at distance 0 by definition; any other
folder without the diagnostics is refused. --figure draws the dose-response: each run's final return
against its advantage distance, one panel per environment, coloured by method as plot.py colours them.

--dose-figure and --dose-csv give it per method and environment, against GAE: the mean of the runs' advantage
distances (and their range) against the method's IQM difference to GAE's in % of GAE's IQM, with its 95% CI,
final and whole-run mean return, from --comparison (scripts/plot.py's comparison.csv of the method's seeds). A run
labelled diag (<env>__<method>-diag__<seed>, --label diag, as bae-diag) logs the diagnostics of the method's
default: its distance stands for that method's, whose returns the comparison holds.
"""

import csv
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import plot  # noqa: E402
from tensorboard_logs import read_scalars  # noqa: E402

TAGS = ("value_gap", "advantage_distance", "advantage_correlation", "advantage_sign_flips")
FINAL_FRACTION = 0.1  # plot.py's default --final-fraction


def run_summary(scalars):
    """{column: value} of one BAE run's scalars ({tag: [(step, value), ...]})."""
    series = {name: np.array([v for _, v in scalars[f"charts/bae_{name}"]]) for name in TAGS}
    tenth = max(1, len(series["advantage_distance"]) // 10)
    value_loss = np.array([v for _, v in scalars["losses/value_loss"]])
    return {
        "updates": len(series["advantage_distance"]),
        **{name: float(values.mean()) for name, values in series.items()},
        "distance_first_10pct": float(series["advantage_distance"][:tenth].mean()),
        "distance_last_10pct": float(series["advantage_distance"][-tenth:].mean()),
        "distance_rms": float(np.sqrt((series["advantage_distance"] ** 2).mean())),
        "value_error": float(np.sqrt(2 * value_loss).mean()),
    }


def final_return(scalars):
    """The mean of the last FINAL_FRACTION of a run's episodes (plot.seed_scores' final); nan without any."""
    returns = np.array([v for _, v in scalars.get("charts/episodic_return", [])])
    return float(returns[-max(1, int(round(len(returns) * FINAL_FRACTION))) :].mean()) if len(returns) else np.nan


def dose_figure(rows, path):
    """Final return against advantage distance, a panel per environment, a colour per method."""
    envs = sorted({r["env"] for r in rows})
    methods = plot.ordered({r["method"] for r in rows})
    fig, axes = plot.plt.subplots(1, len(envs), figsize=(5 * len(envs), 4), squeeze=False)
    for ax, env in zip(axes[0], envs):
        for method in methods:
            points = [
                (r["advantage_distance"], r["final_return"]) for r in rows if (r["env"], r["method"]) == (env, method)
            ]
            if points:
                x, y = zip(*points)
                ax.scatter(x, y, color=plot.colour(method, methods), label=plot.method_label(method))
        ax.set(title=env, xlabel="advantage distance from GAE (relative L2, whole-run mean)", ylabel="final return")
        ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plot.plt.close(fig)


DOSE_SCORES = {"final": "final", "whole-run mean": "whole_run_mean"}  # comparison.csv score: column prefix


def dose_points(rows, comparison):
    """Per (env, method) of rows: the runs' advantage distances (mean, min, max) and, per score of DOSE_SCORES,
    the IQM difference to GAE's with its CI in % of GAE's IQM, from comparison ({(env, score, method): row} of
    plot.py's comparison.csv). A method missing from comparison raises KeyError."""
    distances = {}
    for r in rows:
        distances.setdefault((r["env"], r["method"].removesuffix("-diag")), []).append(r["advantage_distance"])
    points = []
    for (env, method), values in sorted(distances.items()):
        point = {"env": env, "method": method, "runs": len(values), "distance": float(np.mean(values))}
        point.update(distance_min=float(np.min(values)), distance_max=float(np.max(values)))
        for score, key in DOSE_SCORES.items():
            scale = 100 / abs(float(comparison[env, score, "gae"]["iqm"]))
            if method == "gae":
                point.update({f"{key}_pct": 0.0, f"{key}_pct_ci_low": 0.0, f"{key}_pct_ci_high": 0.0})
                continue
            row = comparison[env, score, method]
            for end in ("", "_ci_low", "_ci_high"):
                point[f"{key}_pct{end}"] = float(row[f"iqm_minus_gae{end}"]) * scale
        points.append(point)
    return points


def dose_points_figure(points, path):
    """Return difference to GAE against advantage distance, a panel per score, a marker per environment."""
    methods = plot.ordered({p["method"] for p in points})
    envs = sorted({p["env"] for p in points})
    markers = dict(zip(envs, "osD^v<>"))
    fig, axes = plot.plt.subplots(1, len(DOSE_SCORES), figsize=(6 * len(DOSE_SCORES), 4.5), squeeze=False)
    for ax, (score, key) in zip(axes[0], DOSE_SCORES.items()):
        for p in points:
            y = p[f"{key}_pct"]
            ax.errorbar(
                p["distance"],
                y,
                xerr=[[p["distance"] - p["distance_min"]], [p["distance_max"] - p["distance"]]],
                yerr=[[y - p[f"{key}_pct_ci_low"]], [p[f"{key}_pct_ci_high"] - y]],
                fmt=markers[p["env"]],
                color=plot.colour(p["method"], methods),
                capsize=3,
                label=f"{plot.method_label(p['method'])}, {p['env']}",
            )
        ax.axhline(0, color="grey", linewidth=0.8)
        ax.set(
            title=f"{score} return",
            xlabel="advantage distance from GAE (whole-run mean; bar: range over runs)",
            ylabel="IQM - GAE's IQM, % of GAE's (95% CI)",
        )
    axes[0][-1].legend(fontsize="x-small", loc="best")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plot.plt.close(fig)


def read_comparison(path):
    """{(env, score, method): row} of a plot.py comparison.csv."""
    with open(path) as f:
        return {(r["env"], r["score"], r["method"]): r for r in csv.DictReader(f)}


def main(argv=None):
    p = plot.FlagParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="run folders of --method bae runs (and gae runs, at distance 0)")
    p.add_argument("--csv", help="also write the table to this file")
    p.add_argument("--figure", help="also draw final return against advantage distance to this PNG")
    p.add_argument("--comparison", help="plot.py's comparison.csv of these methods' seeds (for --dose-*)")
    p.add_argument("--dose-figure", help="also draw each method's return difference to GAE against its distance")
    p.add_argument("--dose-csv", help="also write those points to this file")
    args = p.parse_args(argv)
    if (args.dose_figure or args.dose_csv) and not args.comparison:
        p.exit(
            2, "bae_diagnostics.py: error: --dose-figure and --dose-csv need --comparison (plot.py's comparison.csv)\n"
        )
    comparison = {}
    if args.comparison:
        if not os.path.isfile(args.comparison):
            p.exit(2, f"bae_diagnostics.py: error: --comparison: no such file {args.comparison}\n")
        comparison = read_comparison(args.comparison)
    rows = []
    for run in args.runs:
        if not os.path.isdir(run):
            p.exit(2, f"bae_diagnostics.py: error: {run} is not a folder\n")
        name = os.path.basename(os.path.normpath(run))
        try:  # a bad name, or an event file that fails its checksums or does not parse
            env, method, _ = plot.parse_run_name(name) or ("runs", "bae", None)
            scalars = read_scalars(run)
        except ValueError as e:
            p.exit(2, f"bae_diagnostics.py: error: {e}\n")
        missing = [f"charts/bae_{tag}" for tag in TAGS if f"charts/bae_{tag}" not in scalars]
        if method == "gae" and missing:  # GAE's advantages are GAE's
            summary = {"updates": len(scalars.get("losses/value_loss", [])), "advantage_distance": 0.0}
        elif missing:
            p.exit(2, f"bae_diagnostics.py: error: {run} has no {', '.join(missing)} (not a BAE run, or older)\n")
        else:
            summary = run_summary(scalars)
        rows.append({"run": name, "env": env, "method": method, **summary, "final_return": final_return(scalars)})
    columns = ("value_gap", "advantage_distance", "distance_first_10pct", "distance_last_10pct", "distance_rms")
    columns += ("advantage_correlation", "advantage_sign_flips", "value_error", "final_return")
    header = ("gap", "dist", "first", "last", "rms", "corr", "flips", "v err", "return")
    print(f"{'run':52s} {'updates':>7s} " + " ".join(f"{h:>8s}" for h in header))
    for r in rows:  # a GAE run has only its distance, 0
        print(f"{r['run']:52s} {r['updates']:7d} " + " ".join(f"{r[c]:8.3f}" if c in r else " " * 8 for c in columns))
    if args.csv:
        plot.write_csv(args.csv, rows, ["run", "env", "method", "updates", *columns])
    if args.figure:
        dose_figure(rows, args.figure)
    if args.comparison:
        try:
            points = dose_points(rows, comparison)
        except KeyError as e:
            env, score, method = e.args[0]
            p.exit(2, f"bae_diagnostics.py: error: {args.comparison} has no {score} row of {method} on {env}\n")
        if args.dose_csv:
            plot.write_csv(args.dose_csv, points)
        if args.dose_figure:
            dose_points_figure(points, args.dose_figure)


if __name__ == "__main__":
    main()
