"""Procgen runs against the published PPO curve (openai/train-procgen, easy mode, 200 levels), measured as it is.

    python scripts/published_ppo.py RUN [RUN ...] [--published CSV] [--csv OUT.csv] [--figure OUT.png]

The published value at a step (docs/results/published/procgen_ppo_easy200.csv) is, per run, the trailing mean
of the last 100 episodes (baselines' eprewmean, logged after every update) averaged over the 7 updates centred
on that step; then the mean and sample std over its 3 runs. Each run folder here is measured the same way from
its episodes: charts/episodic_return (train) and charts/test_episodic_return (test), the mean of the last 100
that ended by the end of each update (the steps of losses/value_loss), averaged over the updates within 3 of
the one nearest the step. Only steps up to a run's last update are compared; near it fewer than 7 updates
exist (column "updates"). Per method, environment, split and published step: each seed's value, their mean and
its standard error across seeds, the published mean +- std and range of runs, whether the mean lies within
each, how many seeds lie below, within and above the published runs' range (seed against run, like with like),
and the gap of the means in standard errors of that gap (ours' and the published mean's, std / sqrt(3)).
--figure draws each method's mean trailing return over seeds with a band of +- its standard error (on the test
levels at the updates that played them only), beside the published mean +- std and the published runs' own values.
"""

import csv
import os
import sys
import warnings
from typing import NamedTuple

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import plot  # noqa: E402
from tensorboard_logs import read_scalars  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PUBLISHED = os.path.join(ROOT, "docs", "results", "published", "procgen_ppo_easy200.csv")
SPLITS = {"train": "charts/episodic_return", "test": "charts/test_episodic_return"}
WINDOW = 100  # episodes in eprewmean
HALF_SPAN = 3  # the 7 updates centred on a step


def trailing_means(episode_steps, episode_returns, update_steps, window=WINDOW):
    """The mean return of the last `window` episodes ended by each update's step ([U]); nan before the first."""
    order = np.argsort(episode_steps, kind="stable")
    steps, returns = np.asarray(episode_steps)[order], np.asarray(episode_returns, dtype=float)[order]
    cumulative = np.concatenate(([0.0], np.cumsum(returns)))
    ended = np.searchsorted(steps, update_steps, side="right")  # episodes with step <= the update's
    first = np.maximum(ended - window, 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(ended > 0, (cumulative[ended] - cumulative[first]) / (ended - first), np.nan)


def updates_with_episodes(episode_steps, update_steps):
    """[U] bool: True at each update by whose step an episode ended after the previous update's step."""
    ended = np.searchsorted(np.sort(episode_steps), update_steps, side="right")
    return np.diff(ended, prepend=0) > 0


def value_at(update_steps, means, step, half_span=HALF_SPAN):
    """(the mean of `means` over the updates within half_span of the one nearest step, how many there are);
    (nan, 0) past the run's last update or where every one is nan."""
    update_steps = np.asarray(update_steps)
    if not len(update_steps):
        return np.nan, 0
    interval = update_steps[-1] - update_steps[-2] if len(update_steps) > 1 else update_steps[-1]
    if step > update_steps[-1] + interval / 2:
        return np.nan, 0
    nearest = int(np.argmin(np.abs(update_steps - step)))
    window = np.asarray(means)[max(0, nearest - half_span) : nearest + half_span + 1]
    window = window[~np.isnan(window)]
    return (float(window.mean()), len(window)) if len(window) else (np.nan, 0)


def read_published(path):
    """{(env, split): [(step, mean, std, lowest run, highest run, (each run's value)), ...]} of the published
    table."""
    table = {}
    with open(path) as f:
        for row in csv.DictReader(line for line in f if not line.startswith("#")):
            runs = [float(row[k]) for k in row if k.startswith("run")]
            entry = (
                int(row["timesteps"]),
                float(row["mean_over_3_runs"]),
                float(row["std_ddof1"]),
                min(runs),
                max(runs),
                tuple(runs),
            )
            table.setdefault((row["env"], row["split"]), []).append(entry)
    return table


class Curve(NamedTuple):
    """One split of one run, per update: its step, the trailing mean return, whether a new episode ended in it."""

    steps: np.ndarray
    means: np.ndarray
    fresh: np.ndarray


def run_curves(path):
    """{split: Curve} of one run folder."""
    scalars = read_scalars(path, tags={"losses/value_loss", *SPLITS.values()})
    update_steps = np.array([s for s, _ in scalars.get("losses/value_loss", [])])
    curves = {}
    for split, tag in SPLITS.items():
        if scalars.get(tag) and len(update_steps):
            steps, returns = zip(*scalars[tag])
            means = trailing_means(steps, returns, update_steps)
            curves[split] = Curve(update_steps, means, updates_with_episodes(steps, update_steps))
    return curves


def compare(runs, published):
    """The table's rows: runs is {(env, method): {seed: curves}}."""
    rows = []
    for (env, method), seeds in sorted(runs.items()):
        for split in SPLITS:
            curves = {seed: run[split] for seed, run in seeds.items() if split in run}
            for step, mean, std, lowest, highest, published_runs in published.get((env, split), []):
                values = {seed: value_at(curve.steps, curve.means, step) for seed, curve in curves.items()}
                values = {seed: v for seed, v in values.items() if v[1]}
                if len(values) < len(seeds):  # past some seed's end: not a like-for-like mean
                    continue
                per_seed = np.array([v for v, _ in values.values()])
                ours = float(per_seed.mean())
                sem = float(per_seed.std(ddof=1) / np.sqrt(len(per_seed))) if len(per_seed) > 1 else np.nan
                gap_se = np.sqrt(sem**2 + std**2 / len(published_runs))
                rows.append(
                    {
                        "env": env,
                        "method": method,
                        "split": split,
                        "step": step,
                        "seeds": len(values),
                        "updates": min(n for _, n in values.values()),
                        "per_seed": " ".join(f"{v:.2f}" for _, (v, _) in sorted(values.items())),
                        "ours_mean": round(ours, 3),
                        "ours_sem": round(sem, 3),
                        "published_mean": mean,
                        "published_std": std,
                        "within_std": abs(ours - mean) <= std,
                        "within_runs": lowest <= ours <= highest,
                        "seeds_below_runs": int(np.sum(per_seed < lowest)),
                        "seeds_within_runs": int(np.sum((lowest <= per_seed) & (per_seed <= highest))),
                        "seeds_above_runs": int(np.sum(per_seed > highest)),
                        "gap_in_se": round((ours - mean) / gap_se, 2),
                    }
                )
    return rows


def figure(runs, published, path):
    """A panel per environment and split: each method's mean trailing return over seeds with a band of +- its
    standard error, the published mean +- std and the published runs' own values."""
    found = {(env, split) for (env, _), seeds in runs.items() for curves in seeds.values() for split in curves}
    panels = [(env, split) for env in sorted({env for env, _ in found}) for split in SPLITS if (env, split) in found]
    fig, axes = plot.plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4), squeeze=False)
    methods = plot.ordered({method for _, method in runs})
    for ax, (env, split) in zip(axes[0], panels):
        end, interval = 0, 0
        for method in methods:
            curves = [c[split] for c in runs.get((env, method), {}).values() if split in c]
            if not curves:
                continue
            length = min(len(curve.steps) for curve in curves)  # seeds that ran as far
            with warnings.catch_warnings():  # updates before any seed's first episode stay nan
                warnings.simplefilter("ignore", RuntimeWarning)
                steps, means = curves[0].steps[:length], np.array([curve.means[:length] for curve in curves])
                mean = np.nanmean(means, axis=0)
                sem = np.nanstd(means, axis=0, ddof=1) / np.sqrt(np.sum(~np.isnan(means), axis=0))
            # the test levels are played every few updates: their trailing mean drawn at those updates only
            drawn = np.any([curve.fresh[:length] for curve in curves], axis=0) if split == "test" else slice(None)
            steps, mean, sem = steps[drawn], mean[drawn], sem[drawn]
            colour = plot.colour(method, methods)
            seeds = f"{len(curves)} seed{'s' * (len(curves) > 1)}"
            label = f"{plot.method_label(method)} ({seeds}{', mean +- standard error' * (len(curves) > 1)})"
            ax.plot(steps, mean, "o-" if split == "test" else "-", ms=2.5, color=colour, label=label)
            if len(curves) > 1:
                ax.fill_between(steps, mean - sem, mean + sem, color=colour, alpha=0.2, linewidth=0)
            end = max(end, steps[-1])
            interval = int(np.median(np.diff(steps))) if len(steps) > 1 else interval
        points = [p for p in published.get((env, split), []) if p[0] <= end * 1.05]
        if points:
            step, mean, std = (np.array(column) for column in list(zip(*points))[:3])
            ax.errorbar(
                step, mean, yerr=std, fmt="o", color="black", capsize=3, label="published PPO (3 runs, mean +- std)"
            )
            run_steps = [p[0] for p in points for _ in p[5]]
            run_values = [v for p in points for v in p[5]]
            ax.plot(run_steps, run_values, "x", color="grey", label="published PPO, each run")
        every = (
            f"\n(our dots: the test levels, played every {interval:,} steps)" if split == "test" and interval else ""
        )
        ax.set(
            title=f"{env}, {split} levels{every}", xlabel="environment steps", ylabel="mean return, last 100 episodes"
        )
        ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))  # as plot.py: no crowded 6-digit ticks
        ax.legend(fontsize="small")
    fig.tight_layout()
    fig.savefig(f"{path}.tmp.png", dpi=120)
    os.replace(f"{path}.tmp.png", path)
    plot.plt.close(fig)


def main(argv=None):
    p = plot.FlagParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="Procgen run folders, named <env>__<method>__<seed>")
    p.add_argument("--published", default=PUBLISHED, help="the published curve's table")
    p.add_argument("--csv", help="also write the table to this file")
    p.add_argument("--figure", help="also draw the curves beside the published ones to this PNG")
    args = p.parse_args(argv)
    fail = lambda message: p.exit(2, f"published_ppo.py: error: {message}\n")  # noqa: E731
    if not os.path.isfile(args.published):
        fail(f"no published table at {args.published}")
    published, runs = read_published(args.published), {}
    for run in args.runs:
        name = os.path.basename(os.path.normpath(run))
        try:
            parsed = plot.parse_run_name(name)
        except ValueError as e:
            fail(str(e))
        if parsed is None or not os.path.isdir(run):
            fail(f"{run} is not a run folder named <env>__<method>__<seed>")
        env, method, seed = parsed
        if (env, "train") not in published:
            fail(f"{run}: the published table has no {env} (it has {', '.join(sorted({e for e, _ in published}))})")
        try:
            curves = run_curves(run)
        except ValueError as e:  # an event file that fails its checksums or does not parse
            fail(str(e))
        if not curves:
            fail(f"{run} has no episodes and updates logged yet")
        runs.setdefault((env, method), {})[seed] = curves
    rows = compare(runs, published)
    header = f"{'env':10s} {'method':10s} {'split':5s} {'step':>9s} {'seeds':>5s} {'upd':>3s} {'ours':>7s}"
    print(f"{header} {'published':>14s}  in")
    for r in rows:
        theirs = f"{r['published_mean']:.2f} +- {r['published_std']:.2f}"
        inside = " ".join(name for name in ("std", "runs") if r[f"within_{name}"]) or "no"
        print(
            f"{r['env']:10s} {r['method']:10s} {r['split']:5s} {r['step']:9d} {r['seeds']:5d} {r['updates']:3d} "
            f"{r['ours_mean']:7.2f} {theirs:>14s}  {inside}"
        )
    if not rows:  # a run in progress, short of the published table's first step
        first = min(row[0] for env, _ in runs for split in SPLITS for row in published.get((env, split), []))
        print(f"(no row yet: the published table starts at {first:,} steps, and a run here has not reached it)")
    if args.csv:
        with open(f"{args.csv}.tmp", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["env"])
            writer.writeheader()
            writer.writerows(rows)
        os.replace(f"{args.csv}.tmp", args.csv)
    if args.figure:
        figure(runs, published, args.figure)


if __name__ == "__main__":
    main()
