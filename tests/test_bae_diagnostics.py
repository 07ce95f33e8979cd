"""scripts/bae_diagnostics.py on synthetic TensorBoard logs: its table against a direct computation, GAE runs at
distance 0, the dose-response figure, and a run without the diagnostics refused in one line."""

import csv
import os
import subprocess
import sys

import numpy as np
import pytest
from torch.utils.tensorboard import SummaryWriter

from conftest import ROOT

SCRIPT = os.path.join(ROOT, "scripts", "bae_diagnostics.py")
TAGS = ("value_gap", "advantage_distance", "advantage_correlation", "advantage_sign_flips")


def write_run(folder, updates, returns, diagnostics):
    """A run folder: losses/value_loss per update, charts/bae_<tag> from diagnostics, one episode per return."""
    writer = SummaryWriter(str(folder))
    for update in range(updates):
        writer.add_scalar("losses/value_loss", 0.5 * (update + 1), update)
        for tag, values in diagnostics.items():
            writer.add_scalar(f"charts/bae_{tag}", values[update], update)
    for i, value in enumerate(returns):
        writer.add_scalar("charts/episodic_return", value, i)
    writer.close()


def run(*args):
    return subprocess.run([sys.executable, SCRIPT, *args], capture_output=True, text=True)


def test_table_figure_and_gae_at_distance_zero(tmp_path):
    rng = np.random.default_rng(0)
    diagnostics = {tag: rng.uniform(0, 1, 20) for tag in TAGS}
    returns = list(range(1, 31))  # the last 10% of 30 episodes: 28, 29, 30
    write_run(tmp_path / "envA__bae-wide__1", 20, returns, diagnostics)
    write_run(tmp_path / "envA__gae__1", 20, [5.0] * 10, {})
    out = tmp_path / "table.csv"
    result = run(
        str(tmp_path / "envA__bae-wide__1"),
        str(tmp_path / "envA__gae__1"),
        "--csv",
        str(out),
        "--figure",
        str(tmp_path / "dose.png"),
    )
    assert result.returncode == 0, result.stderr
    rows = {r["run"]: r for r in csv.DictReader(open(out))}
    bae = rows["envA__bae-wide__1"]
    for tag in TAGS:
        assert float(bae[tag]) == pytest.approx(diagnostics[tag].mean(), rel=1e-6), tag
    assert float(bae["distance_first_10pct"]) == pytest.approx(diagnostics["advantage_distance"][:2].mean(), rel=1e-6)
    assert float(bae["distance_last_10pct"]) == pytest.approx(diagnostics["advantage_distance"][-2:].mean(), rel=1e-6)
    rms = np.sqrt((diagnostics["advantage_distance"] ** 2).mean())
    assert float(bae["distance_rms"]) == pytest.approx(rms, rel=1e-6)
    assert float(bae["value_error"]) == pytest.approx(np.sqrt(np.arange(1, 21)).mean(), rel=1e-6)
    assert float(bae["final_return"]) == pytest.approx(29.0) and (bae["env"], bae["method"]) == ("envA", "bae-wide")
    gae = rows["envA__gae__1"]
    assert float(gae["advantage_distance"]) == 0.0 and gae["value_gap"] == "" and float(gae["final_return"]) == 5.0
    assert (tmp_path / "dose.png").stat().st_size > 10_000


def test_a_bae_run_without_the_diagnostics_is_refused_in_one_line(tmp_path):
    write_run(tmp_path / "envA__bae__1", 3, [1.0], {"value_gap": [0.1, 0.2, 0.3]})
    result = run(str(tmp_path / "envA__bae__1"))
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1
    assert "has no charts/bae_advantage_distance" in result.stderr
    missing = run(str(tmp_path / "envA__bae__2"))
    assert (missing.returncode, missing.stderr) == (
        2,
        f"bae_diagnostics.py: error: {tmp_path / 'envA__bae__2'} is not a folder\n",
    )


def test_dose_points_per_method_against_gae_with_the_diag_run_standing_for_bae(tmp_path):
    for name, distance in [("envA__bae-m4__1", 0.2), ("envA__bae-m4__2", 0.4), ("envA__bae-diag__1", 0.1)]:
        write_run(tmp_path / name, 4, [1.0], {tag: [distance] * 4 for tag in TAGS})
    write_run(tmp_path / "envA__gae__1", 4, [1.0], {})
    comparison = tmp_path / "comparison.csv"
    with open(comparison, "w", newline="") as f:
        writer = csv.DictWriter(
            f, fieldnames=["env", "score", "method", "iqm", *[f"iqm_minus_gae{e}" for e in ("", "_ci_low", "_ci_high")]]
        )
        writer.writeheader()
        for score, gae_iqm in (("final", 200.0), ("whole-run mean", -50.0)):
            writer.writerow({"env": "envA", "score": score, "method": "gae", "iqm": gae_iqm})
            writer.writerow(
                {
                    "env": "envA",
                    "score": score,
                    "method": "bae",
                    "iqm": 0,
                    "iqm_minus_gae": -10.0,
                    "iqm_minus_gae_ci_low": -20.0,
                    "iqm_minus_gae_ci_high": 4.0,
                }
            )
            writer.writerow(
                {
                    "env": "envA",
                    "score": score,
                    "method": "bae-m4",
                    "iqm": 0,
                    "iqm_minus_gae": 2.0,
                    "iqm_minus_gae_ci_low": -1.0,
                    "iqm_minus_gae_ci_high": 6.0,
                }
            )
    runs = [str(tmp_path / n) for n in ("envA__bae-m4__1", "envA__bae-m4__2", "envA__bae-diag__1", "envA__gae__1")]
    out, figure = tmp_path / "dose.csv", tmp_path / "dose.png"
    result = run(*runs, "--comparison", str(comparison), "--dose-csv", str(out), "--dose-figure", str(figure))
    assert result.returncode == 0, result.stderr
    points = {r["method"]: r for r in csv.DictReader(open(out))}
    assert sorted(points) == ["bae", "bae-m4", "gae"]
    m4, bae, gae = points["bae-m4"], points["bae"], points["gae"]
    assert (m4["runs"], float(m4["distance_min"]), float(m4["distance_max"])) == (
        "2",
        pytest.approx(0.2),
        pytest.approx(0.4),
    )
    assert float(m4["distance"]) == pytest.approx(0.3)
    assert [float(m4[f"final_pct{e}"]) for e in ("", "_ci_low", "_ci_high")] == [1.0, -0.5, 3.0]  # % of 200
    assert [float(m4[f"whole_run_mean_pct{e}"]) for e in ("", "_ci_low", "_ci_high")] == [4.0, -2.0, 12.0]  # of |-50|
    assert (bae["runs"], float(bae["distance"]), float(bae["final_pct"])) == ("1", pytest.approx(0.1), -5.0)
    assert float(gae["distance"]) == 0.0 and float(gae["final_pct"]) == 0.0
    assert figure.stat().st_size > 10_000
    result = run(*runs[:2], str(tmp_path / "envA__gae__1"), "--dose-csv", str(out))
    assert result.returncode == 2 and "--dose-figure and --dose-csv need --comparison" in result.stderr
    write_run(tmp_path / "envA__bae-wide__1", 4, [1.0], {tag: [0.5] * 4 for tag in TAGS})
    result = run(str(tmp_path / "envA__bae-wide__1"), "--comparison", str(comparison), "--dose-csv", str(out))
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1
    assert "has no final row of bae-wide on envA" in result.stderr
