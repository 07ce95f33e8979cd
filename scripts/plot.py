"""The paper's figures and a results table from the TensorBoard logs of a sweep.

    python scripts/plot.py RUNS_DIR --out DIR [--envs ENV ...] [--until STEP] [--final-fraction 0.1] [--reps 2000]

Run folders are named <env>__<method>__<seed> (scripts/sweep.sh; a variant's method is <method>-<label>,
e.g. bae-authors) or <env>__<exp-name>__<method>__<seed>__<time> (the training scripts' default).
Per environment and metric (train return, test return where logged, policy
loss, value loss) it writes DIR/<env>__<metric>.png: the mean across seeds
(line) and the standard deviation (shaded) of each method, each seed's curve
first averaged into --bins bins of environment steps. DIR/all.png is a grid of
all of them. DIR/results.md and DIR/results.csv hold, per method and
environment, the final train return and, where logged, test return (each
seed's mean over the last --final-fraction of its episodes): mean +- std across
seeds, the interquartile mean and P(method > GAE) and P(method > BAE), each with
a 95% stratified-bootstrap confidence interval (rliable's estimators, computed
for all resamples at once), and the mean across seeds of each run's SPS (its
steps over its running time, the time between a stop and a resume left out;
run_sps). DIR/comparison.md (and comparison.csv, seeds.csv) compare on the
train return: a summary row per environment and method, each seed's final and
whole-run mean return, mean losses and SPS, and, for both returns and both
mean losses, the IQM, its difference from GAE's and the two P with 95% CIs, per
environment and min-max normalised across environments (--envs: only those,
e.g. to aggregate the tasks that have more seeds). --until STEP reads only what the runs logged up to that
step: the numbers of a round of runs (a budget) after the runs went on past it.
Both tables read one pipeline, method_statistics.
"""

import argparse
import csv
import difflib
import functools
import os
import sys
import warnings
from collections import defaultdict
from concurrent.futures import ProcessPoolExecutor

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from tensorboard_logs import read_scalars, training_methods  # noqa: E402

METRICS = {
    "train_return": ("charts/episodic_return", "train return"),
    "test_return": ("charts/test_episodic_return", "test return"),
    "policy_loss": ("losses/policy_loss", "policy loss"),
    "value_loss": ("losses/value_loss", "value loss"),
}
SPS_TAG = "charts/SPS"
DRAWN_TAGS = sorted(tag for tag, _ in METRICS.values())
TAGS = {*DRAWN_TAGS, SPS_TAG}
METHOD_ORDER = list(training_methods())
BANDS = "line: mean across seeds; band: +- 1 std"  # what every figure's legend says of its curves
SCORES = {  # comparison.md's scores: name -> seed_rows column
    "final": "final",
    "whole-run mean": "whole_run_mean",
    "value loss": "value_loss_mean",
    "policy loss": "policy_loss_mean",
}
REFERENCES = ("gae", "bae")  # every table gives P(method > each of these)
COLOURS = dict(zip(METHOD_ORDER, ["tab:blue", "tab:red", "tab:green", "tab:purple", "tab:gray", "black"]))
VARIANT_COLOURS = ["tab:orange", "tab:brown", "tab:pink", "tab:olive", "tab:cyan"]


def parse_run_name(name):
    """(env, method, seed) from a run folder name, or None for other folders. A method is one of METHOD_ORDER
    or a variant of one, <method>-<label> (scripts/sweep.sh --label), e.g. bae-authors; a run of another method
    raises ValueError."""
    parts = name.split("__")
    if len(parts) == 3:
        env, method, seed = parts
    elif len(parts) == 5:
        env, _, method, seed, _ = parts
    else:
        return None
    base, _, variant = method.partition("-")
    if (method != base and not variant.isalnum()) or not seed.isdigit():
        return None
    if base not in METHOD_ORDER:  # a run this tool cannot place: refused, never dropped
        raise ValueError(f"run {name}: unknown method '{base}' (the training scripts': {', '.join(METHOD_ORDER)})")
    return env, method, int(seed)


def ordered(methods):
    """The methods in METHOD_ORDER, each method's variants after it, by name."""
    return sorted(methods, key=lambda m: (METHOD_ORDER.index(m.partition("-")[0]), m))


def method_label(method):
    return f"{method.upper()}-PPO"


def colour(method, methods):
    variants = sorted(m for m in methods if m not in COLOURS)
    return COLOURS.get(method) or VARIANT_COLOURS[variants.index(method) % len(VARIANT_COLOURS)]


def read_run(path, until=None):
    """{tag: (steps, values)} of the tags plot.py uses, and "run_sps", of one run folder; only the events at or
    before step `until` where given."""
    series = {
        tag: np.array([e for e in events if until is None or e[0] <= until], dtype=float).reshape(-1, 3)
        for tag, events in read_scalars(path, wall_time=True, tags=TAGS).items()  # columns: step, value, wall time
    }
    series = {tag: s for tag, s in series.items() if len(s)}
    out = {tag: (s[:, 0], s[:, 1]) for tag, s in series.items()}
    if SPS_TAG in series:
        out["run_sps"] = run_sps(*series[SPS_TAG].T)
    return out


def run_folders(runs_dir):
    """{folder name: (env, method, seed)} of the run folders in runs_dir, by name; two folders of one (env,
    method, seed) are refused, naming both, never one of them dropped."""
    try:
        keys = {name: parse_run_name(name) for name in sorted(os.listdir(runs_dir))}
    except ValueError as e:
        print(f"plot.py: error: {e}", file=sys.stderr)
        sys.exit(2)
    keys = {name: key for name, key in keys.items() if key and os.path.isdir(os.path.join(runs_dir, name))}
    first = {}
    for name, key in keys.items():
        if key in first:
            env, method, seed = key
            print(
                f"plot.py: error: two runs of {env} {method} seed {seed} in {runs_dir}: {first[key]} and {name} "
                "(move one aside)",
                file=sys.stderr,
            )
            sys.exit(2)
        first[key] = name
    return keys


def run_length(data):
    """The last step a run logged: that of its last update (losses/value_loss), else of any tag."""
    if "losses/value_loss" in data:
        return int(data["losses/value_loss"][0][-1])
    return int(max(steps[-1] for tag, (steps, _) in data.items() if tag != "run_sps"))


def load_runs(runs_dir, workers=None, envs=None, until=None):
    """{env: {method: {seed: read_run(...)}}} of the environments in envs (default: all), up to step `until`,
    the runs read by `workers` processes (default: one per CPU)."""
    keys = {name: key for name, key in run_folders(runs_dir).items() if envs is None or key[0] in envs}
    with ProcessPoolExecutor(workers) as pool:
        logs = list(pool.map(functools.partial(read_run, until=until), [os.path.join(runs_dir, name) for name in keys]))
    runs = defaultdict(lambda: defaultdict(dict))
    for name, (env, method, seed), data in zip(keys, keys.values(), logs):
        if not data.keys() & set(DRAWN_TAGS):  # nothing to draw: a crash in matplotlib otherwise
            upto = f" up to step {until}" if until is not None else ""
            raise ValueError(f"{os.path.join(runs_dir, name)} logs none of {', '.join(DRAWN_TAGS)}{upto}")
        runs[env][method][seed] = data
    for env, by_method in runs.items():  # one table row compares runs of one length
        lengths = {(m, seed): run_length(data) for m, seeds in by_method.items() for seed, data in seeds.items()}
        if len(set(lengths.values())) > 1:
            named = ", ".join(f"{m} seed {seed}: {steps:,}" for (m, seed), steps in sorted(lengths.items()))
            upto = f"up to --until {until}" if until is not None else "so far"
            raise ValueError(
                f"the runs of {env} differ in length {upto} ({named} steps): compare them up to a common step "
                f"with --until {min(lengths.values())}"
            )
    return runs


def run_sps(steps, sps, wall_times, restart_gap=60.0):
    """Steps per second over a whole run, resumed or not, from its logged SPS (each the average
    since the process started) and their wall times. The time between two logged updates counts
    in full, except where the run was stopped and resumed in between (the time exceeds what the
    later SPS accounts for by more than restart_gap seconds): there only the resumed process's
    own time counts, step gap / SPS."""
    elapsed = steps[0] / sps[0]
    for step_gap, time_gap, speed in zip(np.diff(steps), np.diff(wall_times), sps[1:]):
        own_time = step_gap / speed
        elapsed += own_time if time_gap > own_time + restart_gap else time_gap
    return float(steps[-1] / elapsed)


def binned(steps, values, edges):
    """Mean of the values in each step bin; an empty bin carries the previous bin's mean, and
    bins past the run's last step stay NaN (an unfinished run)."""
    index = np.clip(np.digitize(steps, edges[1:-1]), 0, len(edges) - 2)
    sums = np.bincount(index, weights=values, minlength=len(edges) - 1)
    counts = np.bincount(index, minlength=len(edges) - 1)
    out = np.full(len(edges) - 1, np.nan)
    out[counts > 0] = sums[counts > 0] / counts[counts > 0]
    for i in range(1, len(out)):
        if np.isnan(out[i]):
            out[i] = out[i - 1]
    out[edges[:-1] >= steps.max()] = np.nan
    return out


def evaluation_curve(runs):
    """(steps, [seeds, steps] mean return per evaluation) of runs' test episodes, logged at each evaluation's
    step: one point per evaluation, no bins (nan where a seed has none at a step)."""
    steps = np.unique(np.concatenate([s for s, _ in runs]))
    means = np.full((len(runs), len(steps)), np.nan)
    for row, (s, v) in zip(means, runs):
        index = np.searchsorted(steps, s)
        row[:] = np.bincount(index, v, len(steps)) / np.maximum(np.bincount(index, minlength=len(steps)), 1)
        row[np.bincount(index, minlength=len(steps)) == 0] = np.nan
    return steps, means


def draw(ax, by_method, tag, label, bins):
    """The curves of tag, one per method, on ax; what the title should add about them."""
    seeds_data = [d[tag] for seeds in by_method.values() for d in seeds.values() if tag in d]
    if not seeds_data:
        return ""
    if tag == METRICS["test_return"][0]:  # played every few updates: drawn at those steps, not binned
        for method in ordered(by_method):
            runs = [d[tag] for d in by_method[method].values() if tag in d]
            if not runs:
                continue
            steps, means = evaluation_curve(runs)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                mean, std = np.nanmean(means, 0), np.nanstd(means, 0)
            c = colour(method, by_method)
            ax.plot(steps, mean, "o-", ms=2.5, lw=1, color=c, label=f"{method_label(method)} ({len(runs)})")
            ax.fill_between(steps, mean - std, mean + std, color=c, alpha=0.2)
        ax.set_xlabel("environment steps")
        ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        every = int(np.median(np.diff(steps))) if len(steps) > 1 else 0
        return f" (dots: the test levels, played every {every:,} steps)" if every else ""
    last = max(steps.max() for steps, _ in seeds_data)
    edges = np.linspace(0, last, bins + 1)
    centres = (edges[:-1] + edges[1:]) / 2
    for method in ordered(by_method):
        curves = [binned(*d[tag], edges) for d in by_method[method].values() if tag in d]
        if not curves:
            continue
        curves = np.array(curves)
        with warnings.catch_warnings():  # bins past the end of every run of this method stay NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            mean, std = np.nanmean(curves, 0), np.nanstd(curves, 0)
        ax.plot(centres, mean, color=colour(method, by_method), label=f"{method_label(method)} ({len(curves)})")
        ax.fill_between(centres, mean - std, mean + std, color=colour(method, by_method), alpha=0.2)
    ax.set_xlabel("environment steps")
    ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
    ax.set_ylabel(label)
    ax.grid(alpha=0.3)
    return ""


def seed_scores(by_method, tag, fraction):
    """{method: {seed: (final, whole-run mean)}} of `tag`, over the seeds with at least one episode: the final
    is the mean of the seed's last `fraction` of its episodes, the whole-run mean that of all of them (the area
    under its curve, per episode: sample efficiency)."""
    out = {}
    for method in ordered(by_method):
        scores = {}
        for seed in sorted(by_method[method]):
            values = by_method[method][seed].get(tag, (None, np.array([])))[1]
            if len(values):
                scores[seed] = (
                    float(values[-max(1, int(round(len(values) * fraction))) :].mean()),
                    float(values.mean()),
                )
        if scores:
            out[method] = scores
    return out


def iqm(scores):
    """Interquartile mean of [..., runs, tasks] over its last two axes: the mean of the middle half of the
    scores (scipy's trim_mean at 0.25, as rliable's aggregate_iqm, partitioned as it does so that the sums
    match to the bit), for all leading indices at once."""
    flat = scores.reshape(*scores.shape[:-2], -1)
    cut = int(0.25 * flat.shape[-1])
    middle = np.partition(flat, (cut, flat.shape[-1] - cut - 1), axis=-1)
    return middle[..., cut : flat.shape[-1] - cut].mean(-1)


def probability_of_improvement(x, y):
    """P(X > Y) + 0.5 P(X = Y) over all pairs of runs, per task, averaged over tasks: x [..., n, tasks],
    y [..., m, tasks] (rliable's probability_of_improvement: Mann-Whitney U / nm)."""
    xs, ys = x[..., :, None, :], y[..., None, :, :]
    return ((xs > ys) + 0.5 * (xs == ys)).mean(axis=(-3, -2)).mean(-1)


def bootstrap(statistic, samples, reps, size=0.95, seed=0):
    """(point estimate, CI low, CI high) of statistic(*samples), each sample a [runs, tasks] array: rliable's
    stratified bootstrap (every sample resampled on its own, runs with replacement within each task) with
    percentile intervals, all resamples drawn at once. Seeded per call (seed), so an interval does not depend on
    what else is computed. A sample of one run has no spread to resample: its interval is blank."""
    if min(len(s) for s in samples) < 2:
        return float(statistic(*samples)), "", ""
    rng = np.random.default_rng(seed)
    resampled = [s[rng.integers(len(s), size=(reps, *s.shape)), np.arange(s.shape[1])] for s in samples]
    low, high = np.percentile(statistic(*resampled), [50 * (1 - size), 50 * (1 + size)])
    return float(statistic(*samples)), float(low), float(high)


def std_over_seeds(values):
    """The sample std of the seeds' values; blank for one seed."""
    return float(np.std(values, ddof=1)) if len(values) > 1 else ""


def method_statistics(scores, reps):
    """{method: statistics} of scores {method: [runs, tasks]}: seeds, mean and std across runs (one task),
    IQM, IQM(method) - IQM(GAE) and P(method > reference) for each of REFERENCES, with 95% stratified-bootstrap
    CIs. The one pipeline every table reads; a blank where the method is the reference or it has no runs, and
    for the std and every interval of a sample of one seed."""
    out = {}
    for method, s in scores.items():
        row = {"seeds": len(s), "mean": float(s.mean()), "std": std_over_seeds(s)}
        row["iqm"], row["iqm_ci_low"], row["iqm_ci_high"] = bootstrap(iqm, [s], reps)
        keys = ["iqm_minus_gae", "iqm_minus_gae_ci_low", "iqm_minus_gae_ci_high", "iqm_minus_gae_ci_width_pct"]
        values = ("",) * 4
        if method != "gae" and "gae" in scores:
            difference = bootstrap(lambda x, y: iqm(x) - iqm(y), [s, scores["gae"]], reps)
            # The smallest gain these seeds can resolve: the interval's width as a share of GAE's IQM.
            _, low, high = difference
            width = "" if low == "" else float(100 * (high - low) / abs(iqm(scores["gae"])))
            values = (*difference, width)
        row.update(zip(keys, values))
        for ref in REFERENCES:
            keys = [f"p_over_{ref}", f"p_over_{ref}_ci_low", f"p_over_{ref}_ci_high"]
            values = (
                bootstrap(probability_of_improvement, [s, scores[ref]], reps)
                if method != ref and ref in scores
                else ("",) * 3
            )
            row.update(zip(keys, values))
        out[method] = row
    return out


def normalised_aggregate(tasks):
    """{method: [runs, tasks]} over several environments' {method: [score of each seed]}: the methods every
    environment has, each environment min-max normalised by those methods' runs (a method run on some
    environments only changes nothing), the seeds every environment has for that method."""
    methods = [m for m in ordered(next(iter(tasks.values()))) if all(m in values for values in tasks.values())]
    low = {env: min(min(values[m]) for m in methods) for env, values in tasks.items()}
    high = {env: max(max(values[m]) for m in methods) for env, values in tasks.items()}
    aggregate = {}
    for method in methods:
        n = min(len(values[method]) for values in tasks.values())
        aggregate[method] = np.array(
            [
                [(values[method][i] - low[env]) / ((high[env] - low[env]) or 1.0) for env, values in tasks.items()]
                for i in range(n)
            ]
        )
    return aggregate


def seed_rows(runs, fraction):
    """One row per environment, method and seed with train episodes: final and whole-run mean return, the same
    of its test episodes (nan where none were logged), the mean of its logged value and policy losses, its SPS."""
    rows = []
    for env in sorted(runs):
        test = seed_scores(runs[env], METRICS["test_return"][0], fraction)
        for method, scores in seed_scores(runs[env], METRICS["train_return"][0], fraction).items():
            for seed, (final, whole) in scores.items():
                test_final, test_whole = test.get(method, {}).get(seed, (float("nan"), float("nan")))
                logs = runs[env][method][seed]
                losses = {
                    f"{key}_mean": float(logs[METRICS[key][0]][1].mean()) if METRICS[key][0] in logs else float("nan")
                    for key in ("value_loss", "policy_loss")
                }
                rows.append(
                    {
                        "env": env,
                        "method": method,
                        "seed": seed,
                        "final": final,
                        "whole_run_mean": whole,
                        "test_final": test_final,
                        "test_whole_run_mean": test_whole,
                        **losses,
                        "sps": logs.get("run_sps", float("nan")),
                    }
                )
    return rows


def results_rows(runs, fraction, reps):
    """Per environment, train and test return where logged, and method: the final return's statistics and
    the mean of the seeds' SPS."""
    rows = []
    for env, key in [(env, key) for env in sorted(runs) for key in ("train_return", "test_return")]:
        finals = {
            m: np.array([f for f, _ in v.values()])[:, None]
            for m, v in seed_scores(runs[env], METRICS[key][0], fraction).items()
        }
        for method, stats in method_statistics(finals, reps).items():
            sps = [d["run_sps"] for d in runs[env][method].values() if "run_sps" in d]
            rows.append(
                {
                    "env": env,
                    "return": key.split("_")[0],
                    "method": method,
                    **stats,
                    "sps": float(np.mean(sps)) if sps else "",
                }
            )
    return rows


def comparison_rows(seeds, reps):
    """Per environment, and min-max normalised over all of them, for each of SCORES (the final and whole-run
    mean train return, the mean value and policy loss): each method's statistics (seeds from seed_rows)."""
    rows = []
    for score, column in SCORES.items():
        tasks = defaultdict(lambda: defaultdict(list))
        for r in seeds:
            if not np.isnan(r[column]):
                tasks[r["env"]][r["method"]].append(r[column])
        groups = [(env, {m: np.array(v)[:, None] for m, v in values.items()}) for env, values in tasks.items()]
        if len(tasks) > 1:
            groups.append(("all (min-max normalised)", normalised_aggregate(tasks)))
        for env, scores in groups:
            for method, stats in method_statistics(scores, reps).items():
                rows.append(
                    {
                        "env": env,
                        "score": score,
                        "method": method,
                        **{k: v for k, v in stats.items() if k not in ("mean", "std")},
                    }
                )
    return rows


def estimate_text(r, key, spec):
    """r[key] with its 95% CI, formatted by spec; "no CI" where a sample had one run; blank without an estimate."""
    if r[key] == "":
        return ""
    if r[key + "_ci_low"] == "":
        return f"{r[key]:{spec}} (no CI: 1 seed)"
    return f"{r[key]:{spec}} [{r[key + '_ci_low']:{spec}}, {r[key + '_ci_high']:{spec}}]"


def iqm_text(r, decimals=2):
    return estimate_text(r, "iqm", f".{decimals}f")


def difference_text(r, decimals=2):
    return estimate_text(r, "iqm_minus_gae", f"+.{decimals}f")


def width_text(r):
    return "" if r["iqm_minus_gae_ci_width_pct"] == "" else f"{r['iqm_minus_gae_ci_width_pct']:.0f}%"


def p_text(r, ref):
    return estimate_text(r, f"p_over_{ref}", ".2f")


def spread_text(mean, std, decimals):
    """mean +- std over seeds; the mean alone for one seed."""
    return f"{mean:.{decimals}f}" if std == "" else f"{mean:.{decimals}f} +- {std:.{decimals}f}"


def seeds_spread_text(values, decimals):
    return spread_text(np.mean(values), std_over_seeds(values), decimals)


def summary_lines(seeds, rows):
    """One row per environment and method: the seeds' returns and losses, with the IQMs and P(method > GAE)."""
    estimates = {(r["env"], r["score"], r["method"]): r for r in rows}
    lines = [
        "Per environment and method: final return (mean +- std over seeds, IQM and P(method > GAE) with "
        "95% CIs), the same for the whole-run mean return, each seed's mean value and policy loss "
        "(mean +- std over seeds) and SPS (mean over seeds).",
        "",
        "| environment | method | seeds | final | final IQM | P(method > GAE), final | whole-run IQM | "
        "P(method > GAE), whole-run | value loss | policy loss | SPS |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for env, method in dict.fromkeys((r["env"], r["method"]) for r in seeds):
        mine = [r for r in seeds if (r["env"], r["method"]) == (env, method)]
        final, whole = estimates[env, "final", method], estimates[env, "whole-run mean", method]
        lines.append(
            f"| {env} | {method_label(method)} | {len(mine)} | {seeds_spread_text([r['final'] for r in mine], 1)} | "
            f"{iqm_text(final)} | {p_text(final, 'gae')} | {iqm_text(whole)} | {p_text(whole, 'gae')} | "
            f"{seeds_spread_text([r['value_loss_mean'] for r in mine], 4)} | "
            f"{seeds_spread_text([r['policy_loss_mean'] for r in mine], 4)} | "
            f"{np.mean([r['sps'] for r in mine]):.0f} |"
        )
    return lines


def write_csv(path, table, fields=None):
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields or (list(table[0]) if table else ["env"]))
        writer.writeheader()
        writer.writerows(table)


def write_comparison(seeds, rows, out, fraction):
    write_csv(os.path.join(out, "seeds.csv"), seeds)
    write_csv(os.path.join(out, "comparison.csv"), rows)
    lines = summary_lines(seeds, rows) + [""]
    lines += [
        f"Per seed: train return, final (mean of its last {fraction:.0%} of episodes) and whole-run mean "
        "(mean of all its episodes: sample efficiency); the mean over all updates of the logged value and "
        "policy losses; the run's SPS over its running time.",
        "",
        "| environment | method | seed | final | whole-run mean | value loss | policy loss | SPS |",
        "|---|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['env']} | {method_label(r['method'])} | {r['seed']} | {r['final']:.1f} | {r['whole_run_mean']:.1f} | "
        f"{r['value_loss_mean']:.4f} | {r['policy_loss_mean']:.4f} | {r['sps']:.0f} |"
        for r in seeds
    ]
    lines += [
        "",
        "IQM, the IQM's difference from GAE's (the seeds of both resampled independently) and that interval's width "
        "as a share of GAE's IQM (the smallest difference these seeds can resolve), P(method > GAE) and "
        "P(method > BAE) (P(X > Y) + 0.5 P(X = Y) over pairs of seeds, as rliable's), each with its 95% "
        "stratified-bootstrap CI. Scores: the final and whole-run mean train return, and each seed's mean value and "
        "policy loss (lower is better: a P below 0.5 says the method's loss is lower). The aggregate normalises each "
        "environment to [0, 1] by the lowest and highest score of the runs it aggregates (the methods every "
        "environment has).",
        "",
        "| environment | score | method | seeds | IQM [95% CI] | IQM - GAE's [95% CI] | width / GAE's IQM | "
        "P(method > GAE) [95% CI] | P(method > BAE) [95% CI] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        decimals = 4 if r["score"].endswith("loss") and not r["env"].startswith("all") else 2
        lines.append(
            f"| {r['env']} | {r['score']} | {method_label(r['method'])} | {r['seeds']} | {iqm_text(r, decimals)} | "
            f"{difference_text(r, decimals)} | {width_text(r)} | {p_text(r, 'gae')} | {p_text(r, 'bae')} |"
        )
    with open(os.path.join(out, "comparison.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


def write_tables(rows, out, fraction):
    write_csv(
        os.path.join(out, "results.csv"),
        rows,
        ["env", "return", "method", "seeds", "mean", "std", "iqm", "iqm_ci_low", "iqm_ci_high"]
        + [
            f"{key}{end}"
            for key in ("iqm_minus_gae", "p_over_gae", "p_over_bae")
            for end in ("", "_ci_low", "_ci_high")
        ]
        + ["iqm_minus_gae_ci_width_pct", "sps"],
    )
    lines = [
        f"Final return (train, and test where logged): each seed's mean over its last {fraction:.0%} of episodes.",
        "",
        "| environment | return | method | seeds | mean +- std | IQM [95% CI] | "
        "P(method > GAE) [95% CI] | P(method > BAE) [95% CI] | SPS |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        sps = "" if r["sps"] == "" else f"{r['sps']:.0f}"
        lines.append(
            f"| {r['env']} | {r['return']} | {method_label(r['method'])} | {r['seeds']} | "
            f"{spread_text(r['mean'], r['std'], 1)} | {iqm_text(r, 1)} | {p_text(r, 'gae')} | "
            f"{p_text(r, 'bae')} | {sps} |"
        )
    with open(os.path.join(out, "results.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


def grid_figure(runs, panels, bins):
    """all.png: one row per environment with only the panels it has (no test return for continuous tasks)."""
    envs = sorted(runs)
    row_keys = {env: [key for key in METRICS if (env, key) in panels] for env in envs}
    fig = plt.figure(figsize=(4 * max(map(len, row_keys.values())), 3 * len(envs)), layout="constrained")
    for row, env in zip(fig.subfigures(len(envs), 1, squeeze=False)[:, 0], envs):
        axes = row.subplots(1, len(row_keys[env]), squeeze=False)[0]
        for ax, key in zip(axes, row_keys[env]):
            note = draw(ax, runs[env], *METRICS[key], bins)
            ax.set_title(f"{env}: {METRICS[key][1]}{note}", fontsize=9 if not note else 7)
        handles, labels = axes[0].get_legend_handles_labels()  # beside the row's panels, never over a curve
        row.legend(handles, labels, loc="outside right upper", fontsize=7, title=BANDS, title_fontsize=7)
    return fig


def save_panel(by_method, env, key, bins, out):
    fig, ax = plt.subplots(figsize=(5, 3.5))
    note = draw(ax, by_method, *METRICS[key], bins)
    ax.set_title(f"{env}{note}", fontsize=None if not note else 9)
    ax.legend(fontsize=7, title=BANDS, title_fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1))
    fig.savefig(os.path.join(out, f"{env}__{key}.png"), dpi=100, bbox_inches="tight")
    plt.close(fig)


def save_grid(runs, panels, bins, out):
    fig = grid_figure(runs, panels, bins)
    fig.savefig(os.path.join(out, "all.png"), dpi=80)
    plt.close(fig)


class FlagParser(argparse.ArgumentParser):
    """The parser of the scripts under scripts/ (the training scripts' OneLineErrorParser, without their torch
    import): bad input is one error line and exit status 2; no abbreviated flags, a misspelt or shortened one is
    told the nearest."""

    def __init__(self, *args, **kwargs):
        super().__init__(*args, allow_abbrev=False, **kwargs)

    def error(self, message):
        typed = next((w.split("=")[0] for w in message.split()[2:] if w.startswith("--")), "")
        if message.startswith("unrecognized arguments: ") and typed:
            close = difflib.get_close_matches(
                typed, [s for a in self._actions for s in a.option_strings], n=3, cutoff=0.7
            )
            message += f"; did you mean {' or '.join(close)}?" if close else ""
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def main():
    p = FlagParser(description=__doc__.splitlines()[0])
    p.add_argument("runs_dir", help="folder of run folders (a sweep's --run-dir)")
    p.add_argument("--out", required=True, help="folder for the PNGs and the tables")
    p.add_argument(
        "--envs", nargs="+", metavar="ENV", help="only these environments, named as in the run folders (default: all)"
    )
    p.add_argument(
        "--until",
        type=int,
        metavar="STEP",
        help="only what the runs logged up to this step (a round of runs that went on)",
    )
    p.add_argument("--bins", type=int, default=50, help="step bins per curve")
    p.add_argument("--final-fraction", type=float, default=0.1, help="share of last episodes in the final return")
    p.add_argument("--reps", type=int, default=2000, help="bootstrap resamples for the confidence intervals")
    p.add_argument(
        "--workers", type=int, default=None, help="processes reading logs and drawing (default: one per CPU)"
    )
    args = p.parse_args()
    if not 1 <= args.bins <= 10_000:
        p.exit(2, f"plot.py: error: --bins must be in [1, 10000], got {args.bins}\n")
    if not 0 < args.final_fraction <= 1:  # nan fails this too
        p.exit(2, f"plot.py: error: --final-fraction must be in (0, 1], got {args.final_fraction}\n")
    if not 1 <= args.reps <= 1_000_000:
        p.exit(2, f"plot.py: error: --reps must be in [1, 1000000], got {args.reps}\n")
    if os.path.exists(args.out) and not os.path.isdir(args.out):
        p.exit(2, f"plot.py: error: --out {args.out} is a file, not a folder\n")
    if args.workers is not None and args.workers < 1:
        p.exit(2, f"plot.py: error: --workers must be at least 1, got {args.workers}\n")
    if args.until is not None and args.until < 1:
        p.exit(2, f"plot.py: error: --until must be a step of at least 1, got {args.until}\n")
    if not os.path.isdir(args.runs_dir):
        p.exit(2, f"plot.py: error: {args.runs_dir} is not a folder\n")
    available = {env for env, _, _ in run_folders(args.runs_dir).values()}
    if not available:
        p.exit(2, f"plot.py: error: no run folders named <env>__<method>__<seed> in {args.runs_dir}\n")
    missing = sorted(set(args.envs or ()) - available)
    if missing:
        has = ", ".join(sorted(available))
        p.exit(2, f"plot.py: error: no runs of {', '.join(missing)} in {args.runs_dir} (it has {has})\n")
    try:
        runs = load_runs(args.runs_dir, args.workers, args.envs, args.until)
    except ValueError as e:  # an event file that does not parse, a run with nothing to draw
        p.exit(2, f"plot.py: error: {e}\n")
    if len(runs) > 1 and not set.intersection(*(set(by_method) for by_method in runs.values())):
        has = "; ".join(f"{env}: {', '.join(ordered(by_method))}" for env, by_method in sorted(runs.items()))
        p.exit(2, f"plot.py: error: the environments have no method in common ({has}): choose them with --envs\n")
    try:
        write_outputs(runs, args)
    except OSError as e:
        p.exit(1, f"plot.py: error: could not write to {args.out}: {e.strerror} ({e.filename or ''})\n")


def write_outputs(runs, args):
    """The figures and tables of runs into args.out."""
    os.makedirs(args.out, exist_ok=True)

    panels = [
        (env, key)
        for env in sorted(runs)
        for key in METRICS
        if any(METRICS[key][0] in d for seeds in runs[env].values() for d in seeds.values())
    ]
    with ProcessPoolExecutor(args.workers) as pool:  # the figures are drawn side by side
        figures = [pool.submit(save_panel, runs[env], env, key, args.bins, args.out) for env, key in panels]
        figures.append(pool.submit(save_grid, dict(runs), panels, args.bins, args.out))
        for figure in figures:
            figure.result()

    write_tables(results_rows(runs, args.final_fraction, args.reps), args.out, args.final_fraction)
    seeds = seed_rows(runs, args.final_fraction)
    write_comparison(seeds, comparison_rows(seeds, args.reps), args.out, args.final_fraction)
    print(f"wrote {len(panels)} figures, all.png, results.md/.csv, comparison.md/.csv and seeds.csv to {args.out}")


if __name__ == "__main__":
    sys.exit(main())
