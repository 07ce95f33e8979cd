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
