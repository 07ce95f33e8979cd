"""The paper's claims on its continuous tasks and on Procgen, each checked against a sweep's runs.

    python scripts/paper_claims.py RESULTS_DIR [--margin 10] [--min-seeds 4] [--reps 2000] [--draws 20]
                                   [--variants M ...]

Reads RESULTS_DIR/seeds.csv (written by scripts/plot.py: each seed's final and whole-run mean train return, the
same of its test return where logged (Procgen's test levels), and its mean value and policy loss) and writes
RESULTS_DIR/claims.md and claims.csv: one row per claim, task (of those the runs have) and score,
with P(X > Y) and IQM(X) - IQM(Y) as a share of |IQM(Y)|, each with its 95% stratified-bootstrap CI (plot.py's
estimators), and a verdict:

- "X beats Y": reproduced if a gain is shown (P's interval lies above 0.5, or the difference's above 0); not
  reproduced if P's interval lies below 0.5 or the difference's rules out a gain of --margin % or more;
  undecided otherwise.
- "X is below Y" (a worse return, or a lower loss): the same with the signs turned.
- "X does not beat Y": not reproduced if a gain is shown; reproduced if a gain of --margin % or more is ruled
  out; undecided otherwise.
- "X matches Y": reproduced if the difference's interval lies inside +-margin %; not reproduced if a difference
  is shown (P's interval clear of 0.5, or the difference's clear of 0); undecided otherwise.

Each row also gives the exact two-sided permutation p of the difference of the seeds' means (every split of the
pooled seeds into groups of X's and Y's sizes; no bootstrap, no draw), a check beside the verdict that is not
corrected for the number of claims.

--paired reads the runs as pairs: X's and Y's runs of one seed (same code, machine and precision, run side by
side) are one pair, and only seeds that both have are used. Each row then adds the per-pair differences X - Y,
their mean with a bootstrap over pairs and the paired t interval (95%, as % of |IQM(Y)|), the exact sign-flip
permutation p (all 2^n sign patterns of the n differences; it cannot go below 2 / 2^n: 0.0625 at 5 pairs, 0.002
at 10) and the smallest difference the paired t test finds at 80% power (two-sided 5%; the noncentral t). The
verdict then uses the widest of the three difference intervals (unpaired percentile, paired bootstrap, paired
t): a gain is ruled out only if every one rules it out, and shown only if every one shows it; P(X > Y), which
reads the runs as unpaired, is reported but decides nothing. --without S,T (repeatable; with --paired) adds the
verdict over the pairs without seeds S and T, for a sensitivity check.

A verdict must hold across --draws bootstraps of other seeds (the intervals reported are seed 0's): one whose
interval end lies so near a decision boundary (0.5, 0 or the margin) that the verdict changes from one draw to
another is "edge", with the verdicts it took and in how many draws, so that no verdict depends on the draw.

A claim with no seeds of X or of Y on its task is marked "not run"; one with fewer than --min-seeds seeds of
either, "too few seeds": at 3 seeds against 3 even a complete separation (every seed of X above every seed of
Y, which the bootstrap reads as P = 1.00 [1.00, 1.00]) has a two-sided permutation p of 2 / C(6, 3) = 0.1, at 4
against 4 of 0.03, so the default asks for 4 of each; fewer, and the intervals would claim a certainty the seeds
cannot give.

--variants M ... adds, for each method M of seeds.csv (a BAE variant such as bae-m4, run with --label), the claims
"M beats GAE" and "M beats BAE" on every task the runs have, final and whole-run return.
"""

import argparse
import csv
import itertools
import os
import sys

import numpy as np
from scipy import optimize, stats

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from plot import FlagParser, bootstrap, iqm, method_label, probability_of_improvement, write_csv  # noqa: E402

CHEETAH, MINITAUR = "HalfCheetahBulletEnv-v0", "MinitaurBulletEnv-v0"
QUADRUPED, CARTPOLE = "dm_control-quadruped-run-v0", "dm_control-cartpole-three_poles-v0"
STARPILOT, MINER = "starpilot", "miner"
RETURNS = {"final return": "final", "whole-run mean return": "whole_run_mean"}
TEST_RETURNS = {"final test return": "test_final", "whole-run mean test return": "test_whole_run_mean"}
LOSSES = {"value loss": "value_loss_mean", "policy loss": "policy_loss_mean"}
VERDICTS = ("reproduced", "not reproduced", "undecided", "edge", "too few seeds", "not run")

# (the paper's claim, relation, X, Y, tasks, scores), from its sections on DeepMind Control, PyBullet and Procgen
# and its abstract ("our method reduces the policy and the value loss better than GAE"; on Procgen "better sample
# efficiency and zero-shot generalization", train and test levels). bae-authors is BAE in the authors' released
# configuration (scripts/paper_budget.sh).
CLAIMS = [("BAE is best", "beats", "bae", y, [QUADRUPED, CARTPOLE, CHEETAH], RETURNS) for y in ("gae", "rad", "drac")]
CLAIMS += [
    ("BAE is best (authors' configuration)", "beats", "bae-authors", "gae", [QUADRUPED, CARTPOLE, CHEETAH], RETURNS),
    ("RAD worsens GAE", "below", "rad", "gae", [QUADRUPED, CARTPOLE, MINITAUR], RETURNS),
    ("DrAC worsens GAE", "below", "drac", "gae", [QUADRUPED, MINITAUR], RETURNS),
    ("DrAC fails to improve GAE", "does not beat", "drac", "gae", [CARTPOLE], RETURNS),
    ("BAE keeps GAE's performance", "matches", "bae", "gae", [MINITAUR], RETURNS),
    ("BAE's losses are lower", "below", "bae", "gae", [QUADRUPED, CARTPOLE, CHEETAH, MINITAUR], LOSSES),
    ("BAE beats GAE on Procgen", "beats", "bae", "gae", [STARPILOT, MINER], RETURNS | TEST_RETURNS),
    ("BAE's losses are lower on Procgen", "below", "bae", "gae", [STARPILOT, MINER], LOSSES),
]


def verdict(relation, p_low, p_high, d_low, d_high, margin):
    """The verdict on "X <relation> Y" from P(X > Y)'s and the percentage difference's 95% intervals."""
    if relation == "below":  # X below Y is Y beating X: turn the signs
        return verdict("beats", 1 - p_high, 1 - p_low, -d_high, -d_low, margin)
    gain_shown = p_low > 0.5 or d_low > 0
    if relation == "beats":
        if gain_shown:
            return "reproduced"
        return "not reproduced" if p_high < 0.5 or d_high < margin else "undecided"
    if relation == "does not beat":
        if gain_shown:
            return "not reproduced"
        return "reproduced" if d_high < margin else "undecided"
    if relation == "matches":
        if -margin < d_low and d_high < margin:
            return "reproduced"
        return "not reproduced" if p_low > 0.5 or p_high < 0.5 or d_low > 0 or d_high < 0 else "undecided"
    raise ValueError(f"unknown relation {relation!r}")


def permutation_p(x, y):
    """The exact two-sided permutation p of mean(x) - mean(y): the share of the splits of the pooled values into
    groups of len(x) and len(y) whose difference of means is at least as large in size as the observed one."""
    pooled = np.concatenate([x, y])
    splits = np.array(list(itertools.combinations(range(len(pooled)), len(x))))
    in_x = np.zeros((len(splits), len(pooled)), bool)
    in_x[np.arange(len(splits))[:, None], splits] = True
    differences = (in_x @ pooled) / len(x) - (~in_x @ pooled) / len(y)
    observed = abs(np.mean(x) - np.mean(y))
    return float(np.mean(np.abs(differences) >= observed * (1 - 1e-12)))


def sign_flip_p(differences):
    """The exact two-sided sign-flip permutation p of mean(differences) [n]: the share of the 2^n sign patterns
    whose mean is at least as large in size as the observed one."""
    d = np.asarray(differences, dtype=float)
    signs = np.array(list(itertools.product((1.0, -1.0), repeat=len(d))))
    return float(np.mean(np.abs(signs @ d) >= abs(d.sum()) * (1 - 1e-12)))


def paired_t_interval(differences, size=0.95):
    """(low, high) of the paired t interval of mean(differences) [n]."""
    d = np.asarray(differences, dtype=float)
    half = stats.t.ppf(0.5 + size / 2, len(d) - 1) * d.std(ddof=1) / np.sqrt(len(d))
    return float(d.mean() - half), float(d.mean() + half)


def detectable_difference(differences, power=0.8, alpha=0.05):
    """The smallest true mean difference that the two-sided paired t test at level alpha finds with the given
    power, for the pairs' spread (std of differences [n]): where the noncentral t's power reaches it."""
    n = len(differences)
    se, critical = np.std(differences, ddof=1) / np.sqrt(n), stats.t.ppf(1 - alpha / 2, n - 1)

    def shortfall(noncentrality):  # the lower tail, nil where it matters, comes out nan for large noncentrality
        lower = np.nan_to_num(stats.nct.cdf(-critical, n - 1, noncentrality))
        return stats.nct.sf(critical, n - 1, noncentrality) + lower - power

    return float(optimize.brentq(shortfall, 0.0, 40.0) * se)


def read_seeds(path):
    """{(env, method): {column: {seed: value}}} of a seeds.csv, for the seeds that have a value (test returns:
    those that logged test episodes)."""
    table = {}
    with open(path) as f:
        for row in csv.DictReader(f):
            columns = table.setdefault((row["env"], row["method"]), {})
            for column in [*RETURNS.values(), *TEST_RETURNS.values(), *LOSSES.values()]:
                value = float(row.get(column) or "nan")
                if not np.isnan(value):
                    columns.setdefault(column, {})[int(row["seed"])] = value
    return table


def variant_claims(variants, tasks):
    """The claims "M beats GAE" and "M beats BAE" of each variant M, on the tasks given."""
    return [(f"{m} beats {y.upper()}", "beats", m, y, tasks, RETURNS) for m in variants for y in ("gae", "bae")]


def judge(relation, x_runs, y_runs, margin, reps, draws, paired):
    """The verdict on "X <relation> Y" from {seed: score} of each, the readings behind it (those of bootstrap
    seed 0) and the verdicts it took across the draws."""
    xs, ys = (np.array(list(runs.values()))[:, None] for runs in (x_runs, y_runs))
    scale = 100 / abs(iqm(ys))
    row = {}
    if paired:
        pairs = sorted(set(x_runs) & set(y_runs))
        differences = np.array([x_runs[s] - y_runs[s] for s in pairs]) * scale
        t_low, t_high = paired_t_interval(differences)
        row.update(
            pairs=len(pairs),
            pair_differences=" ".join(f"{s}:{(x_runs[s] - y_runs[s]):+.4g}" for s in pairs),
            paired_t_ci_low=t_low,
            paired_t_ci_high=t_high,
            sign_flip_p=sign_flip_p(differences),
            detectable_pct=detectable_difference(differences),
        )
    taken = {}  # verdict: the draws (bootstrap seeds) that gave it
    for seed in range(draws):
        if not paired or seed == 0:  # paired, P is only reported: seed 0's
            p = bootstrap(probability_of_improvement, [xs, ys], reps, seed=seed)
        d = bootstrap(lambda a, b: (iqm(a) - iqm(b)) * scale, [xs, ys], reps, seed=seed)
        (p_low, p_high), (low, high) = p[1:], d[1:]
        if paired:  # the widest of the difference intervals: each must rule a gain out, or show it
            b = bootstrap(lambda a: a.mean(axis=(-2, -1)), [differences[:, None]], reps, seed=seed)
            low, high = min(low, b[1], row["paired_t_ci_low"]), max(high, b[2], row["paired_t_ci_high"])
            p_low, p_high = 0.0, 1.0  # P(X > Y) reads the runs as unpaired: it decides nothing here
        taken.setdefault(verdict(relation, p_low, p_high, low, high, margin), []).append(seed)
        if seed == 0:  # the intervals reported
            row.update(zip(["p", "p_ci_low", "p_ci_high"], p))
            row.update(zip(["difference_pct", "difference_pct_ci_low", "difference_pct_ci_high"], d))
            if paired:
                row.update(zip(["paired_mean_pct", "paired_bootstrap_ci_low", "paired_bootstrap_ci_high"], b))
    ranked = sorted(taken, key=lambda v: -len(taken[v]))
    across = ", ".join(f"{v} {len(taken[v])}/{draws}" for v in ranked)
    return (ranked[0] if len(taken) == 1 else "edge"), row, across


def claim_rows(seeds, margin, min_seeds, reps, claims=CLAIMS, draws=20, paired=False, without=()):
    """One row per claim, task and score; seeds is read_seeds'. With paired, the runs are read as pairs of one
    seed; each entry of without (a set of seeds) adds the verdict over the pairs without those seeds."""
    rows, present = [], {env for env, _ in seeds}
    for claim, relation, x, y, tasks, scores in claims:
        for task in (task for task in tasks if task in present):
            for score, column in scores.items():
                row = {"claim": claim, "x": x, "relation": relation, "y": y, "task": task, "score": score}
                x_runs, y_runs = (seeds.get((task, m), {}).get(column, {}) for m in (x, y))
                if paired:  # only the seeds both have
                    x_runs, y_runs = (
                        {s: v for s, v in r.items() if s in x_runs and s in y_runs} for r in (x_runs, y_runs)
                    )
                row.update(x_seeds=len(x_runs), y_seeds=len(y_runs))
                fewest = min(len(x_runs), len(y_runs))
                if fewest < min_seeds:
                    rows.append({**row, "verdict": "too few seeds" if fewest else "not run"})
                    continue
                row["verdict"], readings, across = judge(relation, x_runs, y_runs, margin, reps, draws, paired)
                row.update(readings)
                row["permutation_p"] = permutation_p(list(x_runs.values()), list(y_runs.values()))
                row["verdicts_across_draws"] = across
                for dropped in without:
                    kept = [{s: v for s, v in r.items() if s not in dropped} for r in (x_runs, y_runs)]
                    key = "verdict_without_" + "_".join(map(str, sorted(dropped)))
                    if min(map(len, kept)) < min_seeds:
                        row[key] = "too few seeds"
                    else:
                        row[key] = judge(relation, *kept, margin, reps, draws, paired)[0]
                rows.append(row)
    return rows


PAIRED_COLUMNS = ["pairs", "pair_differences", "paired_mean_pct", "paired_bootstrap_ci_low", "paired_bootstrap_ci_high"]
PAIRED_COLUMNS += ["paired_t_ci_low", "paired_t_ci_high", "sign_flip_p", "detectable_pct"]


def interval_text(estimate, low, high):
    return f"{estimate:+.1f}% [{low:+.1f}%, {high:+.1f}%]"


def write_claims(rows, out, margin, min_seeds, paired=False, without=()):
    without_keys = ["verdict_without_" + "_".join(map(str, sorted(d))) for d in without]
    write_csv(
        os.path.join(out, "claims.csv"),
        rows,
        ["claim", "x", "relation", "y", "task", "score", "x_seeds", "y_seeds"]
        + [f"{key}{end}" for key in ("p", "difference_pct") for end in ("", "_ci_low", "_ci_high")]
        + ["permutation_p"]
        + (PAIRED_COLUMNS if paired else [])
        + ["verdict", "verdicts_across_draws"]
        + without_keys,
    )
    header = "| claim | X | relation | Y | task | score | seeds X / Y | P(X > Y) [95% CI] | IQM(X) - IQM(Y) [95% CI] "
    header += "| permutation p |"
    if paired:
        header += " mean X - Y, bootstrap over pairs [95% CI] | paired t [95% CI] | sign-flip p | detectable (80%) |"
    header += " verdict |" + "".join(f" without seeds {', '.join(map(str, sorted(d)))} |" for d in without)
    lines = [
        f"The paper's claims, checked (scripts/paper_claims.py, margin {margin:g}%, a verdict from {min_seeds} seeds "
        "each): P(X > Y) and IQM(X) - IQM(Y) as a % of |IQM(Y)|, each with its 95% stratified-bootstrap CI; for a "
        "loss, lower is better; the exact two-sided permutation p of the difference of the seeds' means (not "
        "corrected for the number of claims). A verdict that changes with the bootstrap's seed is 'edge', with the "
        "verdicts it took across the draws.",
        "",
        header,
        "|---" * header.count(" |") + "|",
    ]
    if paired:
        lines[0] += (
            " Read as pairs (--paired; seeds of X and Y paired by number): the mean of the pairs' differences X - Y "
            "as a % of |IQM(Y)| with a bootstrap over pairs and the paired t interval, the exact sign-flip p (at n "
            "pairs never below 2 / 2^n), the smallest difference the paired t test finds at 80% power; the verdict "
            "uses the widest of the three intervals, and P(X > Y), an unpaired reading, decides nothing."
        )
    for r in rows:
        cells = ["", "", ""]
        if "p" in r:
            cells = [
                f"{r['p']:.2f} [{r['p_ci_low']:.2f}, {r['p_ci_high']:.2f}]",
                interval_text(r["difference_pct"], r["difference_pct_ci_low"], r["difference_pct_ci_high"]),
                f"{r['permutation_p']:.3g}",
            ]
        if paired:
            cells += ["", "", "", ""]
            if "p" in r:
                mean = r["paired_mean_pct"]
                cells[-4:] = [
                    interval_text(mean, r["paired_bootstrap_ci_low"], r["paired_bootstrap_ci_high"]),
                    interval_text(mean, r["paired_t_ci_low"], r["paired_t_ci_high"]),
                    f"{r['sign_flip_p']:.3g}",
                    f"{r['detectable_pct']:.1f}%",
                ]
        cells.append(r["verdict"] + (f" ({r['verdicts_across_draws']})" if r["verdict"] == "edge" else ""))
        cells += [r.get(key, "") for key in without_keys]
        lines.append(
            f"| {r['claim']} | {method_label(r['x'])} | {r['relation']} | {method_label(r['y'])} | {r['task']} | "
            f"{r['score']} | {r['x_seeds']} / {r['y_seeds']} | " + " | ".join(cells) + " |"
        )
    with open(os.path.join(out, "claims.md"), "w") as f:
        f.write("\n".join(lines) + "\n")


def seed_set(text):
    """--without's value: comma-separated seed numbers."""
    try:
        seeds = frozenset(int(s) for s in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seed numbers separated by commas, got {text!r}") from None
    return seeds


def main():
    p = FlagParser(description=__doc__.splitlines()[0])
    p.add_argument("results_dir", help="folder with scripts/plot.py's seeds.csv; claims.md and claims.csv go there")
    p.add_argument("--margin", type=float, default=10.0, help="the smallest difference that counts, in %% of Y's IQM")
    p.add_argument(
        "--min-seeds", type=int, default=4, help="the fewest seeds of X and of Y that get a verdict (at least 2)"
    )
    p.add_argument("--reps", type=int, default=2000, help="bootstrap resamples for the confidence intervals")
    p.add_argument(
        "--draws", type=int, default=20, help="bootstrap seeds a verdict must hold across, else it is 'edge'"
    )
    p.add_argument(
        "--variants",
        nargs="+",
        default=[],
        metavar="M",
        help="methods of seeds.csv (BAE variants, e.g. bae-m4) also checked against GAE and BAE on every task",
    )
    p.add_argument("--paired", action="store_true", help="read X's and Y's runs of one seed as a pair (see above)")
    p.add_argument(
        "--without",
        type=seed_set,
        action="append",
        default=[],
        metavar="S[,S...]",
        help="with --paired: also the verdict without these seeds' pairs (repeatable)",
    )
    args = p.parse_args()
    if args.without and not args.paired:
        p.exit(2, "paper_claims.py: error: --without needs --paired\n")
    path = os.path.join(args.results_dir, "seeds.csv")
    if not os.path.isfile(path):
        p.exit(2, f"paper_claims.py: error: no {path}: run scripts/plot.py on the runs first\n")
    if args.margin <= 0:
        p.exit(2, f"paper_claims.py: error: --margin must be positive, got {args.margin:g}\n")
    if args.draws < 1:
        p.exit(2, f"paper_claims.py: error: --draws must be at least 1, got {args.draws}\n")
    if args.min_seeds < 2:
        p.exit(2, f"paper_claims.py: error: --min-seeds must be at least 2, got {args.min_seeds}\n")
    seeds = read_seeds(path)
    methods = sorted({method for _, method in seeds})
    unknown = [m for m in args.variants if m not in methods]
    if unknown:
        known = ", ".join(methods)
        p.exit(2, f"paper_claims.py: error: --variants: no runs of {unknown[0]!r} in seeds.csv (it has {known})\n")
    tasks = sorted({env for env, _ in seeds})
    claims = CLAIMS + variant_claims(args.variants, tasks)
    rows = claim_rows(seeds, args.margin, args.min_seeds, args.reps, claims, args.draws, args.paired, args.without)
    write_claims(rows, args.results_dir, args.margin, args.min_seeds, args.paired, args.without)
    counts = {v: sum(r["verdict"] == v for r in rows) for v in VERDICTS}
    print(f"wrote claims.md and claims.csv to {args.results_dir}: " + ", ".join(f"{n} {v}" for v, n in counts.items()))


if __name__ == "__main__":
    sys.exit(main())
