"""scripts/paper_claims.py: the verdict rules, and the table on a seeds.csv with known answers."""

import csv
import os
import subprocess
import sys

import pytest

from conftest import ROOT, same_table

CLAIMS = os.path.join(ROOT, "scripts", "paper_claims.py")
COLUMNS = ["env", "method", "seed", "final", "whole_run_mean", "test_final", "test_whole_run_mean"]
COLUMNS += ["value_loss_mean", "policy_loss_mean", "sps"]


@pytest.mark.parametrize(
    "relation,p,difference,expected",
    [
        ("beats", (0.6, 1.0), (+2.0, +30.0), "reproduced"),
        ("beats", (0.0, 0.4), (-30.0, -2.0), "not reproduced"),  # the reverse holds
        ("beats", (0.3, 0.9), (-5.0, +8.0), "not reproduced"),  # a gain of 10% or more is ruled out
        ("beats", (0.3, 0.9), (-5.0, +12.0), "undecided"),
        ("beats", (0.5, 1.0), (+0.3, +8.0), "reproduced"),  # a gain below the margin, but shown
        ("below", (0.0, 0.4), (-30.0, -2.0), "reproduced"),
        ("below", (0.6, 1.0), (+2.0, +30.0), "not reproduced"),
        ("below", (0.3, 0.9), (-8.0, +5.0), "not reproduced"),  # a drop of 10% or more is ruled out
        ("below", (0.3, 0.9), (-12.0, +5.0), "undecided"),
        ("below", (0.0, 0.5), (-8.0, -0.3), "reproduced"),
        ("does not beat", (0.2, 0.8), (-15.0, +9.0), "reproduced"),
        ("does not beat", (0.6, 1.0), (+1.0, +5.0), "not reproduced"),
        ("does not beat", (0.4, 1.0), (+1.0, +5.0), "not reproduced"),  # a small gain, shown by the difference
        ("does not beat", (0.2, 0.8), (-15.0, +11.0), "undecided"),
        ("matches", (0.2, 0.8), (-9.0, +9.0), "reproduced"),
        ("matches", (0.55, 1.0), (+1.0, +9.0), "reproduced"),  # within the margin, though P is clear of 0.5
        ("matches", (0.55, 1.0), (+1.0, +25.0), "not reproduced"),
        ("matches", (0.2, 0.8), (-9.0, +11.0), "undecided"),
        ("matches", (0.2, 0.8), (+11.0, +25.0), "not reproduced"),  # a difference shown, though P is not clear
        ("matches", (0.0, 1.0), (-25.0, -0.5), "not reproduced"),  # so with --paired, where P decides nothing
    ],
)
def test_verdict_rules(relation, p, difference, expected):
    from paper_claims import verdict

    assert verdict(relation, *p, *difference, margin=10.0) == expected


def write_seeds(path, scores, tests=None):
    """A seeds.csv with {(env, method): [final of each seed]}; whole-run mean = final / 2, losses = final / 1000;
    the test returns from tests {(env, method): [test final of each seed]} (whole-run: half), else nan."""
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=COLUMNS)
        writer.writeheader()
        for (env, method), finals in scores.items():
            for seed, final in enumerate(finals, start=1):
                writer.writerow(
                    {
                        "env": env,
                        "method": method,
                        "seed": seed,
                        "final": final,
                        "whole_run_mean": final / 2,
                        "test_final": (tests or {}).get((env, method), [float("nan")] * seed)[seed - 1],
                        "test_whole_run_mean": (tests or {}).get((env, method), [float("nan")] * seed)[seed - 1] / 2,
                        "value_loss_mean": final / 1000,
                        "policy_loss_mean": -final / 1000,
                        "sps": 100.0,
                    }
                )


def test_claims_table_on_known_seeds(tmp_path):
    cartpole, cheetah = "dm_control-cartpole-three_poles-v0", "HalfCheetahBulletEnv-v0"
    write_seeds(
        tmp_path / "seeds.csv",
        {
            (cartpole, "gae"): [100.0, 101.0, 102.0, 103.0],
            (cartpole, "bae"): [150.0, 151.0, 152.0, 153.0],  # every seed above every GAE seed
            (cartpole, "rad"): [100.5, 101.5, 102.5, 103.5],  # interleaved with GAE, within 1%
            (cartpole, "drac"): [50.0, 51.0, 52.0],  # three seeds, far below GAE's
            (cheetah, "gae"): [1000.0, 2000.0, 3000.0, 4000.0],
            (cheetah, "bae"): [1100.0, 2100.0, 3100.0, 4100.0],  # +100 on a wide spread: undecided
            (cheetah, "drac"): [3000.0],  # one seed only
            ("MinitaurBulletEnv-v0", "gae"): [10.0, 11.0, 12.0, 13.0],  # and no BAE there
            ("starpilot", "gae"): [8.0, 8.5, 9.0, 9.5],
            ("starpilot", "bae"): [8.1, 8.6, 9.1, 9.6],  # +0.1 on train: undecided
        },
        tests={("starpilot", "gae"): [7.0, 7.5, 8.0, 8.5], ("starpilot", "bae"): [9.0, 9.5, 10.0, 10.5]},
    )

    def claims(*flags):
        result = subprocess.run(
            [sys.executable, CLAIMS, str(tmp_path), "--reps", "500", *flags], capture_output=True, text=True
        )
        assert result.returncode == 0, result.stderr
        return {
            (r["claim"], r["x"], r["y"], r["task"], r["score"]): r
            for r in csv.DictReader(open(tmp_path / "claims.csv"))
        }

    rows = claims()
    best = rows["BAE is best", "bae", "gae", cartpole, "final return"]
    assert float(best["p"]) == float(best["p_ci_low"]) == 1.0 and best["verdict"] == "reproduced"
    assert float(best["difference_pct"]) == pytest.approx(100 * 50.0 / 101.5)  # IQMs 151.5 and 101.5
    assert rows["BAE is best", "bae", "rad", cartpole, "final return"]["verdict"] == "reproduced"
    rad = rows["RAD worsens GAE", "rad", "gae", cartpole, "final return"]
    assert float(rad["difference_pct_ci_low"]) > -10 and rad["verdict"] == "not reproduced"
    assert rows["BAE is best", "bae", "gae", cheetah, "final return"]["verdict"] == "undecided"
    drac = rows["BAE is best", "bae", "drac", cheetah, "final return"]
    assert (drac["x_seeds"], drac["y_seeds"], drac["verdict"], drac["p"]) == ("4", "1", "too few seeds", "")
    # Three seeds against four: every DrAC seed below every GAE seed, which is no verdict below --min-seeds.
    fails = ("DrAC fails to improve GAE", "drac", "gae", cartpole, "final return")
    assert (rows[fails]["x_seeds"], rows[fails]["verdict"], rows[fails]["p"]) == ("3", "too few seeds", "")
    # Losses: BAE's are higher (final / 1000), and its policy losses lower (-final / 1000).
    assert rows["BAE's losses are lower", "bae", "gae", cartpole, "value loss"]["verdict"] == "not reproduced"
    assert rows["BAE's losses are lower", "bae", "gae", cartpole, "policy loss"]["verdict"] == "reproduced"
    assert rows["BAE keeps GAE's performance", "bae", "gae", "MinitaurBulletEnv-v0", "final return"]["verdict"] == (
        "not run"
    )
    # Procgen: train and test returns and the losses; nothing of a task the runs do not have (Quadruped, miner).
    procgen = {key[4]: r["verdict"] for key, r in rows.items() if key[0] == "BAE beats GAE on Procgen"}
    assert procgen == {
        "final return": "undecided",
        "whole-run mean return": "undecided",
        "final test return": "reproduced",  # every BAE seed above every GAE seed
        "whole-run mean test return": "reproduced",
    }
    assert rows["BAE's losses are lower on Procgen", "bae", "gae", "starpilot", "value loss"]["verdict"] != "not run"
    assert not [key for key in rows if key[3] in ("dm_control-quadruped-run-v0", "miner")]
    table = (tmp_path / "claims.md").read_text()
    assert "margin 10%, a verdict from 4 seeds each" in table
    row = f"| BAE is best | BAE-PPO | beats | GAE-PPO | {cartpole} | final return | 4 / 4 | 1.00 [1.00, 1.00] |"
    assert row in table
    assert claims("--min-seeds", "3")[fails]["verdict"] == "reproduced"


def test_variant_claims_against_gae_and_bae_on_every_task(tmp_path):
    cartpole, cheetah = "dm_control-cartpole-three_poles-v0", "HalfCheetahBulletEnv-v0"
    write_seeds(
        tmp_path / "seeds.csv",
        {
            (cartpole, "gae"): [100.0, 101.0, 102.0, 103.0, 104.0, 105.0],
            (cartpole, "bae"): [110.0, 111.0, 112.0, 113.0, 114.0, 115.0],
            (cartpole, "bae-m4"): [150.0, 151.0, 152.0, 153.0],  # above every GAE and BAE seed
            (cartpole, "bae-noise"): [105.0, 106.0, 107.0, 108.0],  # above GAE, below BAE
            (cheetah, "gae"): [1000.0, 1001.0, 1002.0, 1003.0],
            (cheetah, "bae"): [1000.0, 1001.0, 1002.0, 1003.0],
            (cheetah, "bae-m4"): [1000.5, 1001.5, 1002.5, 1003.5],  # no variant bae-noise on HalfCheetah
        },
    )
    result = subprocess.run(
        [sys.executable, CLAIMS, str(tmp_path), "--reps", "500", "--variants", "bae-m4", "bae-noise"],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr
    rows = {(r["claim"], r["task"], r["score"]): r for r in csv.DictReader(open(tmp_path / "claims.csv"))}
    m4 = rows["bae-m4 beats BAE", cartpole, "final return"]
    assert (m4["x"], m4["y"], m4["x_seeds"], m4["y_seeds"]) == ("bae-m4", "bae", "4", "6")
    assert float(m4["p_ci_low"]) == 1.0 and m4["verdict"] == "reproduced"
    assert rows["bae-m4 beats GAE", cartpole, "whole-run mean return"]["verdict"] == "reproduced"
    assert rows["bae-noise beats GAE", cartpole, "final return"]["verdict"] == "reproduced"
    assert rows["bae-noise beats BAE", cartpole, "final return"]["verdict"] == "not reproduced"
    assert rows["bae-m4 beats GAE", cheetah, "final return"]["verdict"] == "not reproduced"  # within 0.1%
    assert rows["bae-noise beats GAE", cheetah, "final return"]["verdict"] == "not run"
    assert not [key for key in rows if key[0].startswith("bae-") and "loss" in key[2]]
    assert "| bae-m4 beats BAE | BAE-M4-PPO | beats | BAE-PPO |" in (tmp_path / "claims.md").read_text()
    result = subprocess.run(
        [sys.executable, CLAIMS, str(tmp_path), "--variants", "bae-wide"], capture_output=True, text=True
    )
    assert result.returncode == 2 and result.stderr == (
        "paper_claims.py: error: --variants: no runs of 'bae-wide' in seeds.csv (it has bae, bae-m4, bae-noise, gae)\n"
    )


def test_claims_refuse_bad_input_in_one_line_and_explain_their_flags(tmp_path):
    result = subprocess.run([sys.executable, CLAIMS, str(tmp_path)], capture_output=True, text=True)
    assert result.returncode == 2 and result.stderr.count("\n") == 1 and "run scripts/plot.py" in result.stderr
    (tmp_path / "seeds.csv").write_text(",".join(COLUMNS) + "\n")
    result = subprocess.run([sys.executable, CLAIMS, str(tmp_path), "--margin", "0"], capture_output=True, text=True)
    assert result.returncode == 2 and result.stderr == "paper_claims.py: error: --margin must be positive, got 0\n"
    result = subprocess.run([sys.executable, CLAIMS, str(tmp_path), "--min-seeds", "1"], capture_output=True, text=True)
    assert result.returncode == 2 and result.stderr == "paper_claims.py: error: --min-seeds must be at least 2, got 1\n"
    result = subprocess.run([sys.executable, CLAIMS, "--help"], capture_output=True, text=True)
    assert result.returncode == 0 and "--margin MARGIN" in result.stdout and "% of Y's IQM" in result.stdout
    assert "--min-seeds MIN_SEEDS" in result.stdout


@pytest.mark.slow
def test_committed_claims_regenerate_from_the_committed_seeds(tmp_path):
    """docs/results/2M/claims.csv is what paper_claims.py makes of the committed seeds.csv (RESULTS.md's command;
    seeds.csv itself is checked against the event files by test_sweep_and_plot.py)."""
    committed = os.path.join(ROOT, "docs", "results", "2M")
    with open(os.path.join(committed, "seeds.csv")) as f:
        (tmp_path / "seeds.csv").write_text(f.read())
    result = subprocess.run([sys.executable, CLAIMS, str(tmp_path)], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    with open(os.path.join(committed, "claims.csv")) as expected, open(tmp_path / "claims.csv") as regenerated:
        assert same_table(list(csv.DictReader(regenerated)), list(csv.DictReader(expected)))


def test_the_permutation_p_counts_every_split_of_the_pooled_seeds():
    from paper_claims import permutation_p

    # Splits of {1, 2, 3, 4} into two pairs: only {3, 4} | {1, 2} and its mirror differ by 2 or more in size.
    assert permutation_p([3.0, 4.0], [1.0, 2.0]) == pytest.approx(2 / 6)
    assert permutation_p([1.0, 2.0, 3.0], [1.0, 2.0, 3.0]) == 1.0
    # 5 seeds all above 10 others: only the observed split and its mirror are as extreme, 2 / C(15, 5).
    assert permutation_p([10.0 + s for s in range(5)], [float(s) for s in range(10)]) == pytest.approx(2 / 3003)


def test_a_verdict_that_changes_with_the_bootstraps_seed_is_edge(monkeypatch):
    """Where the interval's end crosses the margin from one draw to the next, the verdict is 'edge', with the
    verdicts it took and in how many draws; the intervals reported stay those of seed 0."""
    import numpy as np
    import paper_claims

    def bootstrap(statistic, samples, reps, seed=0):  # P's interval undecided, the difference's end at the margin
        return (
            (0.4, 0.3, 0.9)
            if len(samples) == 2 and statistic is paper_claims.probability_of_improvement
            else (
                -5.0,
                -20.0,
                10.5 if seed % 4 else 9.5,
            )
        )

    monkeypatch.setattr(paper_claims, "bootstrap", bootstrap)
    seeds = {("env", m): {"final": dict(enumerate(np.arange(5.0), start=1))} for m in ("x", "y")}
    claims = [("X beats Y", "beats", "x", "y", ["env"], {"final return": "final"})]
    [row] = paper_claims.claim_rows(seeds, 10.0, 4, 100, claims, draws=8)
    assert row["verdict"] == "edge" and row["verdicts_across_draws"] == "undecided 6/8, not reproduced 2/8"
    assert row["difference_pct_ci_high"] == 9.5
    [stable] = paper_claims.claim_rows(seeds, 10.0, 4, 100, claims, draws=1)
    assert stable["verdict"] == "not reproduced" and stable["verdicts_across_draws"] == "not reproduced 1/1"


def test_paired_readings_on_pairs_whose_paired_and_unpaired_answers_differ(tmp_path):
    """GAE's five seeds spread wide and BAE is each seed's GAE plus 2 to 4: unpaired, the gain is lost in the
    spread; paired, every pair shows it. The sign-flip p is then the smallest five pairs allow, 2 / 2^5, where the
    unpaired permutation p is large; the paired t interval is clear of 0 where the unpaired one is not."""
    gae = [100.0, 200.0, 300.0, 400.0, 500.0]
    bae = [g + d for g, d in zip(gae, [2.0, 3.0, 4.0, 3.0, 2.0])]
    write_seeds(tmp_path / "seeds.csv", {("starpilot", "gae"): gae, ("starpilot", "bae"): bae})
    result = subprocess.run(
        [sys.executable, CLAIMS, str(tmp_path), "--reps", "500", "--draws", "2", "--paired", "--without", "1,2"],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr
    rows = {
        r["score"]: r for r in csv.DictReader(open(tmp_path / "claims.csv")) if r["claim"] == "BAE beats GAE on Procgen"
    }
    final = rows["final return"]
    assert float(final["permutation_p"]) > 0.5 and float(final["difference_pct_ci_low"]) < 0
    assert float(final["sign_flip_p"]) == pytest.approx(2 / 32)
    scale = 100 / 300.0  # IQM of GAE's five seeds: the mean of the middle three
    assert float(final["paired_mean_pct"]) == pytest.approx(2.8 * scale)
    d = [2.0, 3.0, 4.0, 3.0, 2.0]
    half = 2.7764451051977987 * (sum((x - 2.8) ** 2 for x in d) / 4) ** 0.5 / 5**0.5  # t(0.975, 4) sd / sqrt(5)
    assert float(final["paired_t_ci_low"]) == pytest.approx((2.8 - half) * scale)
    assert float(final["paired_t_ci_high"]) == pytest.approx((2.8 + half) * scale)
    assert 0 < float(final["paired_t_ci_low"]) and 0 < float(final["paired_bootstrap_ci_low"])
    assert final["pair_differences"] == "1:+2 2:+3 3:+4 4:+3 5:+2" and final["pairs"] == "5"
    # The smallest difference found at 80% power: (t(0.975, 4) + about 1) standard errors.
    assert 3.6 < float(final["detectable_pct"]) / (scale * half / 2.7764451051977987) < 3.9
    # The verdict takes the widest interval: the unpaired one keeps it undecided, and so does dropping pairs 1-2
    # (three pairs, under --min-seeds).
    assert final["verdict"] == "undecided" and final["verdict_without_1_2"] == "too few seeds"
    table = (tmp_path / "claims.md").read_text()
    assert "| sign-flip p | detectable (80%) | verdict | without seeds 1, 2 |" in table


def test_the_widest_interval_decides_a_paired_verdict(tmp_path):
    """Four pairs whose differences spread both ways: the percentile bootstrap of the IQMs rules out a 10% gain,
    the paired t interval (t(0.975, 3) = 3.18 standard errors) does not, so --paired says undecided where
    unpaired says not reproduced."""
    gae = [100.0, 101.0, 102.0, 103.0]
    bae = [108.0, 99.0, 109.0, 92.0]
    write_seeds(tmp_path / "seeds.csv", {("starpilot", "gae"): gae, ("starpilot", "bae"): bae})

    def final_row(*flags):
        result = subprocess.run(
            [sys.executable, CLAIMS, str(tmp_path), "--reps", "500", "--draws", "2", *flags], capture_output=True
        )
        assert result.returncode == 0, result.stderr
        [row] = [r for r in csv.DictReader(open(tmp_path / "claims.csv")) if r["score"] == "final return"][:1]
        return row

    unpaired, paired = final_row(), final_row("--paired")
    assert float(unpaired["difference_pct_ci_high"]) < 10 < float(paired["paired_t_ci_high"])
    assert (unpaired["verdict"], paired["verdict"]) == ("not reproduced", "undecided")


def test_p_of_improvement_alone_shows_no_paired_gain(monkeypatch):
    """P(X > Y)'s interval above 0.5 shows a gain unpaired; read as pairs, only the difference intervals decide,
    and a paired t interval that holds 0 leaves the claim undecided."""
    import numpy as np
    import paper_claims

    def bootstrap(statistic, samples, reps, seed=0):  # P's interval above 0.5; both bootstraps' differences above 0
        return (0.7, 0.6, 0.9) if statistic is paper_claims.probability_of_improvement else (5.0, 1.0, 9.0)

    monkeypatch.setattr(paper_claims, "bootstrap", bootstrap)
    y = dict(enumerate(np.arange(100.0, 105.0), start=1))
    x = {s: v + d for (s, v), d in zip(y.items(), [5.0, 5.0, 5.0, 5.0, -14.0])}  # paired t: 1.2 +- 10.6
    seeds = {("env", "x"): {"final": x}, ("env", "y"): {"final": y}}
    claims = [("X beats Y", "beats", "x", "y", ["env"], {"final return": "final"})]
    [unpaired] = paper_claims.claim_rows(seeds, 10.0, 4, 100, claims, draws=1)
    [paired] = paper_claims.claim_rows(seeds, 10.0, 4, 100, claims, draws=1, paired=True)
    assert float(paired["paired_t_ci_low"]) < 0 < float(paired["paired_bootstrap_ci_low"])
    assert (unpaired["verdict"], paired["verdict"]) == ("reproduced", "undecided")


def test_sign_flip_p_and_without_needs_paired():
    from paper_claims import sign_flip_p

    assert sign_flip_p([1.0, 1.0, 1.0]) == pytest.approx(2 / 8)
    assert sign_flip_p([1.0, -1.0]) == 1.0
    assert sign_flip_p([1.0, 1.0, 1.0, -1.0]) == pytest.approx(10 / 16)  # |sum| >= 2: all but the 6 of sum 0
    result = subprocess.run([sys.executable, CLAIMS, ROOT, "--without", "1"], capture_output=True, text=True)
    assert result.returncode == 2 and result.stderr == "paper_claims.py: error: --without needs --paired\n"
