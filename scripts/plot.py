"""The paper's figures and a results table from the TensorBoard logs of a sweep.

    python scripts/plot.py RUNS_DIR --out DIR [--final-fraction 0.1] [--reps 2000]

Run folders are named <env>__<method>__<seed> (scripts/sweep.sh) or
<env>__<exp-name>__<method>__<seed>__<time> (the training scripts' default).
Per environment and metric (train return, test return where logged, policy
loss, value loss) it writes DIR/<env>__<metric>.png: the mean across seeds
(line) and the standard deviation (shaded) of each method, each seed's curve
first averaged into --bins bins of environment steps. DIR/all.png is a grid of
all of them. DIR/results.md and DIR/results.csv hold, per method and
environment, the final train return and, where logged, test return (each
seed's mean over the last --final-fraction of its episodes): mean +- std across
seeds, the interquartile mean with a 95% stratified-bootstrap confidence
interval, the probability that BAE improves on each baseline (rliable), and
the mean across seeds of each run's SPS (its steps over its running time,
the time between a stop and a resume left out; run_sps). DIR/comparison.md
(and comparison.csv, seeds.csv) compare on the train return: a summary row
per environment and method, each seed's final and whole-run mean return,
mean losses and SPS, and the IQM and P(BAE > method) of both returns with
95% CIs, per environment and min-max normalised across environments.
"""

import argparse
import csv
import os
import sys
import warnings
from collections import defaultdict

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from rliable import library as rly  # noqa: E402
from rliable import metrics  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from tensorboard_logs import read_scalars  # noqa: E402

METRICS = {
    "train_return": ("charts/episodic_return", "train return"),
    "test_return": ("charts/test_episodic_return", "test return"),
    "policy_loss": ("losses/policy_loss", "policy loss"),
    "value_loss": ("losses/value_loss", "value loss"),
}
SPS_TAG = "charts/SPS"
METHOD_ORDER = ["gae", "bae", "rad", "drac"]
COLOURS = {"gae": "tab:blue", "bae": "tab:red", "rad": "tab:green", "drac": "tab:purple"}


def parse_run_name(name):
    """(env, method, seed) from a run folder name, or None for other folders."""
    parts = name.split("__")
    if len(parts) == 3:
        env, method, seed = parts
    elif len(parts) == 5:
        env, _, method, seed, _ = parts
    else:
        return None
    if method not in METHOD_ORDER or not seed.isdigit():
        return None
    return env, method, int(seed)


def load_runs(runs_dir):
    """{env: {method: {seed: {tag: (steps, values)}}}}"""
    runs = defaultdict(lambda: defaultdict(dict))
    for name in sorted(os.listdir(runs_dir)):
        key = parse_run_name(name)
        if key is None or not os.path.isdir(os.path.join(runs_dir, name)):
            continue
        scalars = read_scalars(os.path.join(runs_dir, name), wall_time=True)
        env, method, seed = key
        series = {tag: np.array(scalars[tag], dtype=float).reshape(-1, 3)  # columns: step, value, wall time
                  for tag in [t for t, _ in METRICS.values()] + [SPS_TAG] if tag in scalars}
        runs[env][method][seed] = {tag: (s[:, 0], s[:, 1]) for tag, s in series.items()}
        if SPS_TAG in series and len(series[SPS_TAG]):
            runs[env][method][seed]["run_sps"] = run_sps(*series[SPS_TAG].T)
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


def draw(ax, by_method, tag, label, bins):
    seeds_data = [d[tag] for seeds in by_method.values() for d in seeds.values() if tag in d]
    if not seeds_data:
        return False
    last = max(steps.max() for steps, _ in seeds_data)
    edges = np.linspace(0, last, bins + 1)
    centres = (edges[:-1] + edges[1:]) / 2
    for method in [m for m in METHOD_ORDER if m in by_method]:
        curves = [binned(*d[tag], edges) for d in by_method[method].values() if tag in d]
        if not curves:
            continue
        curves = np.array(curves)
        with warnings.catch_warnings():  # bins past the end of every run of this method stay NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            mean, std = np.nanmean(curves, 0), np.nanstd(curves, 0)
        ax.plot(centres, mean, color=COLOURS[method], label=f"{method.upper()}-PPO ({len(curves)})")
        ax.fill_between(centres, mean - std, mean + std, color=COLOURS[method], alpha=0.2)
    ax.set_xlabel("environment steps")
    ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
    ax.set_ylabel(label)
    ax.grid(alpha=0.3)
    return True


def final_returns(by_method, tag, fraction):
    """{method: [final return of each seed]}: mean of the last `fraction` of its episodes of `tag`."""
    out = {}
    for method in [m for m in METHOD_ORDER if m in by_method]:
        finals = []
        for seed in sorted(by_method[method]):
            data = by_method[method][seed].get(tag)
            if data is not None and len(data[1]):
                values = data[1]
                finals.append(float(values[-max(1, int(round(len(values) * fraction))):].mean()))
        if finals:
            out[method] = finals
    return out


def interval_estimates(scores, func, reps):
    """rliable's point estimates and 95% CIs, with numpy's global RNG (which its bootstrap draws from,
    whatever random_state it is given) seeded first: the same table every time, and each environment's
    intervals independent of the other environments in the folder."""
    np.random.seed(0)
    return rly.get_interval_estimates(scores, func, reps=reps)


def results_rows(runs, fraction, reps):
    rows = []
    for env, key in [(env, key) for env in sorted(runs) for key in ("train_return", "test_return")]:
        finals = final_returns(runs[env], METRICS[key][0], fraction)
        if not finals:
            continue
        # rliable takes {method: [runs, tasks]}; each method is bootstrapped over its own seeds.
        scores = {m: np.array(v, dtype=float)[:, None] for m, v in finals.items()}
        iqm, ci = interval_estimates(scores, lambda x: np.array([metrics.aggregate_iqm(x)]), reps)
        for method, values in finals.items():
            row = {"env": env, "return": key.split("_")[0], "method": method, "seeds": len(values),
                   "mean": np.mean(values),
                   "std": np.std(values, ddof=1) if len(values) > 1 else 0.0,
                   "iqm": float(iqm[method][0]), "iqm_ci_low": float(ci[method][0, 0]),
                   "iqm_ci_high": float(ci[method][1, 0]), "p_bae_better": "", "sps": ""}
            sps = [d["run_sps"] for d in runs[env][method].values() if "run_sps" in d]
            if sps:
                row["sps"] = float(np.mean(sps))
            if method != "bae" and "bae" in scores:
                row["p_bae_better"] = float(metrics.probability_of_improvement(scores["bae"], scores[method]))
            rows.append(row)
    return rows


def whole_run_means(by_method, tag):
    """{method: [mean over all its episodes of each seed]}: the area under its curve, per episode."""
    return {method: [float(by_method[method][seed][tag][1].mean()) for seed in sorted(by_method[method])
                     if tag in by_method[method][seed] and len(by_method[method][seed][tag][1])]
            for method in METHOD_ORDER if method in by_method}


def comparison(runs, fraction, reps):
    """Per environment and over all of them, for the final return and the whole-run mean return:
    each method's IQM with its 95% stratified-bootstrap CI, and P(BAE > method) with its CI (rliable).
    The aggregate takes the methods that every environment has, min-max normalises each environment by
    those methods' runs (a method run on some environments only changes nothing) and keeps the seeds that every
    environment has for that method. Returns (seed rows, comparison rows)."""
    tag = METRICS["train_return"][0]
    seed_rows, rows, scores = [], [], {}
    for env in sorted(runs):
        for score, values in (("final", final_returns(runs[env], tag, fraction)), ("whole-run mean", whole_run_means(runs[env], tag))):
            values = {m: v for m, v in values.items() if v}
            if not values:
                continue
            scores[env, score] = values
            if score == "final":
                for method, finals in values.items():
                    for seed, final, mean in zip(sorted(runs[env][method]), finals, whole_run_means(runs[env], tag)[method]):
                        logs = runs[env][method][seed]
                        losses = {f"{key}_mean": float(logs[METRICS[key][0]][1].mean()) if METRICS[key][0] in logs
                                  else float("nan") for key in ("value_loss", "policy_loss")}
                        seed_rows.append({"env": env, "method": method, "seed": seed, "final": final,
                                          "whole_run_mean": mean, **losses, "sps": logs.get("run_sps", float("nan"))})
    for score in ("final", "whole-run mean"):
        tasks = {env: values for (env, kind), values in scores.items() if kind == score}
        groups = [(env, {m: np.array(v, dtype=float)[:, None] for m, v in values.items()}) for env, values in tasks.items()]
        if len(tasks) > 1:
            methods = [m for m in METHOD_ORDER if all(m in values for values in tasks.values())]
            low = {env: min(min(values[m]) for m in methods) for env, values in tasks.items()}
            high = {env: max(max(values[m]) for m in methods) for env, values in tasks.items()}
            aggregate = {}
            for method in methods:
                n = min(len(values[method]) for values in tasks.values())
                aggregate[method] = np.array([[(values[method][i] - low[env]) / ((high[env] - low[env]) or 1.0)
                                               for env, values in tasks.items()] for i in range(n)])
            groups.append(("all (min-max normalised)", aggregate))
        for env, matrices in groups:
            iqm, iqm_ci = interval_estimates(matrices, lambda x: np.array([metrics.aggregate_iqm(x)]), reps)
            pairs = {m: (matrices["bae"], matrices[m]) for m in matrices if m != "bae" and "bae" in matrices}
            p_bae, p_ci = interval_estimates(pairs, metrics.probability_of_improvement, reps) if pairs else ({}, {})
            for method in matrices:
                rows.append({"env": env, "score": score, "method": method, "seeds": len(matrices[method]),
                             "iqm": float(iqm[method][0]), "iqm_ci_low": float(iqm_ci[method][0, 0]),
                             "iqm_ci_high": float(iqm_ci[method][1, 0]),
                             "p_bae_better": float(np.squeeze(p_bae[method])) if method in pairs else "",
                             "p_ci_low": float(np.ravel(p_ci[method])[0]) if method in pairs else "",
                             "p_ci_high": float(np.ravel(p_ci[method])[-1]) if method in pairs else ""})
    return seed_rows, rows


def iqm_text(r):
    return f"{r['iqm']:.2f} [{r['iqm_ci_low']:.2f}, {r['iqm_ci_high']:.2f}]"


def p_bae_text(r):
    return "" if r["p_bae_better"] == "" else f"{r['p_bae_better']:.2f} [{r['p_ci_low']:.2f}, {r['p_ci_high']:.2f}]"


def spread_text(values, decimals):
    std = np.std(values, ddof=1) if len(values) > 1 else 0.0
    return f"{np.mean(values):.{decimals}f} +- {std:.{decimals}f}"


def summary_lines(seed_rows, rows):
    """One row per environment and method: the seeds' returns and losses, with the IQMs and P(BAE > method)."""
    estimates = {(r["env"], r["score"], r["method"]): r for r in rows}
    lines = ["Per environment and method: final return (mean +- std over seeds, IQM and P(BAE > method) with "
             "95% CIs), the same for the whole-run mean return, each seed's mean value and policy loss "
             "(mean +- std over seeds) and SPS (mean over seeds).", "",
             "| environment | method | seeds | final | final IQM | P(BAE > method), final | whole-run IQM | "
             "P(BAE > method), whole-run | value loss | policy loss | SPS |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for env, method in dict.fromkeys((r["env"], r["method"]) for r in seed_rows):
        seeds = [r for r in seed_rows if (r["env"], r["method"]) == (env, method)]
        final, whole = estimates[env, "final", method], estimates[env, "whole-run mean", method]
        lines.append(f"| {env} | {method.upper()}-PPO | {len(seeds)} | {spread_text([r['final'] for r in seeds], 1)} | "
                     f"{iqm_text(final)} | {p_bae_text(final)} | {iqm_text(whole)} | {p_bae_text(whole)} | "
                     f"{spread_text([r['value_loss_mean'] for r in seeds], 4)} | "
                     f"{spread_text([r['policy_loss_mean'] for r in seeds], 4)} | "
                     f"{np.mean([r['sps'] for r in seeds]):.0f} |")
    return lines


def write_comparison(seed_rows, rows, out, fraction):
    for name, table in (("seeds", seed_rows), ("comparison", rows)):
        with open(os.path.join(out, f"{name}.csv"), "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(table[0]) if table else ["env"])
            writer.writeheader()
            writer.writerows(table)
    lines = summary_lines(seed_rows, rows) + [""]
    lines += [f"Per seed: train return, final (mean of its last {fraction:.0%} of episodes) and whole-run mean "
             "(mean of all its episodes: sample efficiency); the mean over all updates of the logged value and "
             "policy losses; the run's SPS over its running time.", "",
             "| environment | method | seed | final | whole-run mean | value loss | policy loss | SPS |",
             "|---|---|---|---|---|---|---|---|"]
    lines += [f"| {r['env']} | {r['method'].upper()}-PPO | {r['seed']} | {r['final']:.1f} | {r['whole_run_mean']:.1f} | "
              f"{r['value_loss_mean']:.4f} | {r['policy_loss_mean']:.4f} | {r['sps']:.0f} |" for r in seed_rows]
    lines += ["", "IQM with 95% stratified-bootstrap CIs, and P(BAE > method) with its 95% CI (rliable). The "
              "aggregate normalises each environment to [0, 1] by the lowest and highest score of the runs it aggregates "
              "(the methods every environment has).",
              "", "| environment | score | method | seeds | IQM [95% CI] | P(BAE > method) [95% CI] |",
              "|---|---|---|---|---|---|"]
    lines += [f"| {r['env']} | {r['score']} | {r['method'].upper()}-PPO | {r['seeds']} | {iqm_text(r)} | {p_bae_text(r)} |"
              for r in rows]
    with open(os.path.join(out, "comparison.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


def write_tables(rows, out, fraction):
    fields = ["env", "return", "method", "seeds", "mean", "std", "iqm", "iqm_ci_low", "iqm_ci_high",
              "p_bae_better", "sps"]
    with open(os.path.join(out, "results.csv"), "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    lines = [f"Final return (train, and test where logged): each seed's mean over its last {fraction:.0%} "
             "of episodes.", "", "| environment | return | method | seeds | mean +- std | IQM [95% CI] | "
             "P(BAE > method) | SPS |", "|---|---|---|---|---|---|---|---|"]
    for r in rows:
        p = "" if r["p_bae_better"] == "" else f"{r['p_bae_better']:.2f}"
        sps = "" if r["sps"] == "" else f"{r['sps']:.0f}"
        lines.append(f"| {r['env']} | {r['return']} | {r['method'].upper()}-PPO | {r['seeds']} | "
                     f"{r['mean']:.1f} +- {r['std']:.1f} | {r['iqm']:.1f} [{r['iqm_ci_low']:.1f}, "
                     f"{r['iqm_ci_high']:.1f}] | {p} | {sps} |")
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
            draw(ax, runs[env], *METRICS[key], bins)
            ax.set_title(f"{env}: {METRICS[key][1]}", fontsize=9)
        axes[0].legend(fontsize=7)
    return fig


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs_dir", help="folder of run folders (a sweep's --run-dir)")
    p.add_argument("--out", required=True, help="folder for the PNGs and the tables")
    p.add_argument("--bins", type=int, default=50, help="step bins per curve")
    p.add_argument("--final-fraction", type=float, default=0.1, help="share of last episodes in the final return")
    p.add_argument("--reps", type=int, default=2000, help="bootstrap resamples for the confidence intervals")
    args = p.parse_args()
    if not os.path.isdir(args.runs_dir):
        p.exit(2, f"plot.py: error: {args.runs_dir} is not a folder\n")
    runs = load_runs(args.runs_dir)
    if not runs:
        p.exit(2, f"plot.py: error: no run folders named <env>__<method>__<seed> in {args.runs_dir}\n")
    os.makedirs(args.out, exist_ok=True)

    panels = [(env, key) for env in sorted(runs) for key in METRICS
              if any(METRICS[key][0] in d for seeds in runs[env].values() for d in seeds.values())]
    for env, key in panels:
        fig, ax = plt.subplots(figsize=(5, 3.5))
        draw(ax, runs[env], *METRICS[key], args.bins)
        ax.set_title(env)
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(os.path.join(args.out, f"{env}__{key}.png"), dpi=100)
        plt.close(fig)
    fig = grid_figure(runs, panels, args.bins)
    fig.savefig(os.path.join(args.out, "all.png"), dpi=80)
    plt.close(fig)

    write_tables(results_rows(runs, args.final_fraction, args.reps), args.out, args.final_fraction)
    write_comparison(*comparison(runs, args.final_fraction, args.reps), args.out, args.final_fraction)
    print(f"wrote {len(panels)} figures, all.png, results.md/.csv, comparison.md/.csv and seeds.csv to {args.out}")


if __name__ == "__main__":
    sys.exit(main())
