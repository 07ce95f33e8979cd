"""scripts/plot.py's vectorised statistics against rliable, and scripts/tensorboard_logs.py's reader against
TensorBoard's EventAccumulator."""

import logging
import os

import numpy as np
import pytest
from rliable import library as rly
from rliable import metrics
from tensorboard.backend.event_processing.event_accumulator import EventAccumulator
from torch.utils.tensorboard import SummaryWriter

import plot
from conftest import ROOT, read_scalars

SHAPES = [(1, 1), (2, 1), (3, 1), (5, 1), (10, 1), (4, 3), (10, 4), (7, 2)]


@pytest.mark.parametrize("shape", SHAPES)
def test_point_estimates_equal_rliables_to_the_bit(shape):
    rng = np.random.default_rng(sum(shape))
    for _ in range(20):
        x = rng.normal(size=shape).round(rng.integers(0, 3))  # rounded: ties too
        y = rng.normal(size=(rng.integers(1, 11), shape[1])).round(1)
        assert plot.iqm(x) == metrics.aggregate_iqm(x)
        assert plot.probability_of_improvement(x, y) == metrics.probability_of_improvement(x, y)
    assert plot.probability_of_improvement(x, x) == 0.5


def test_statistics_of_a_batch_of_resamples_equal_one_at_a_time():
    rng = np.random.default_rng(3)
    x, y = rng.normal(size=(6, 10, 3)), rng.normal(size=(6, 8, 3))
    assert np.array_equal(plot.iqm(x), [metrics.aggregate_iqm(s) for s in x])
    assert np.allclose(
        plot.probability_of_improvement(x, y),
        [metrics.probability_of_improvement(a, b) for a, b in zip(x, y)],
        rtol=0,
        atol=1e-12,
    )


@pytest.mark.slow  # thousands of rliable resamples: a statistics cross-check, not a unit test
def test_intervals_agree_with_rliables_within_monte_carlo_error():
    rng = np.random.default_rng(0)
    x, y = rng.normal(size=(10, 2)), rng.normal(0.5, size=(8, 2))
    reps = 4000
    np.random.seed(1)  # rliable's bootstrap draws from numpy's global RNG
    point, ci = rly.get_interval_estimates({"x": x}, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=reps)
    _, p_ci = rly.get_interval_estimates({"p": (x, y)}, metrics.probability_of_improvement, reps=reps)
    iqm, low, high = plot.bootstrap(plot.iqm, [x], reps)
    assert iqm == point["x"][0]
    # The spread of the IQM's bootstrap distribution sets the scale; a 2.5% quantile from 4000 resamples has a
    # standard error of about 0.04 of it, so two independent estimates agree to well within 0.25 of it.
    spread = np.std([metrics.aggregate_iqm(x[rng.integers(10, size=10)]) for _ in range(2000)])
    assert abs(low - ci["x"][0, 0]) < 0.25 * spread and abs(high - ci["x"][1, 0]) < 0.25 * spread
    _, p_low, p_high = plot.bootstrap(plot.probability_of_improvement, [x, y], reps)
    assert abs(p_low - np.ravel(p_ci["p"])[0]) < 0.03 and abs(p_high - np.ravel(p_ci["p"])[-1]) < 0.03
    assert p_low < p_high and low < iqm < high


def test_one_seed_gets_its_estimate_and_no_interval():
    one, many = np.array([[3.0]]), np.array([[1.0], [2.0], [4.0]])
    assert plot.bootstrap(plot.iqm, [one], 100) == (3.0, "", "")
    assert plot.bootstrap(plot.probability_of_improvement, [many, one], 100) == (1 / 3, "", "")
    stats = plot.method_statistics({"gae": one, "bae": many}, 100)
    assert stats["gae"]["std"] == "" and stats["bae"]["std"] == pytest.approx(np.std([1, 2, 4], ddof=1))
    assert stats["bae"]["iqm_minus_gae"] == pytest.approx(7 / 3 - 3)
    assert stats["bae"]["iqm_minus_gae_ci_width_pct"] == ""
    assert plot.iqm_text(stats["gae"]) == "3.00 (no CI: 1 seed)"
    assert plot.p_text(stats["bae"], "gae") == "0.33 (no CI: 1 seed)"
    low, high = stats["bae"]["iqm_ci_low"], stats["bae"]["iqm_ci_high"]
    assert plot.iqm_text(stats["bae"]) == f"2.33 [{low:.2f}, {high:.2f}]" and low < high


def accumulator_scalars(run_path):
    logging.getLogger("tensorboard").setLevel(logging.ERROR)
    accumulator = EventAccumulator(str(run_path), size_guidance={"scalars": 0})
    accumulator.Reload()
    return {
        tag: [(e.step, e.value, e.wall_time) for e in accumulator.Scalars(tag)]
        for tag in accumulator.Tags()["scalars"]
        if accumulator.Scalars(tag)
    }


def write_run_resumed_twice(run, counters):
    """A run stopped at step 10 and resumed from 6, stopped at 12 and resumed from 9, in three event files written
    in that order, each then named with the writer counter of `counters` (TensorBoard's name:
    events.out.tfevents.<time>.<host>.<pid>.<counter><suffix>): the names, not how many writers this process
    made before, decide how they sort. The last file ends in a record cut short by a killed writer."""
    for counter, (purge_step, last) in zip(counters, ((None, 10), (6, 12), (9, 15))):
        writer = SummaryWriter(str(run), purge_step=purge_step, filename_suffix=f".{purge_step}")
        for step in range(purge_step or 1, last + 1):
            writer.add_scalar("a", step * 1.5, step)
            if step % 2 == 0:
                writer.add_scalar("b", -step, step)
        writer.close()
        [written] = run.glob(f"*.{purge_step}")
        written.rename(run / f"events.out.tfevents.1700000000.host.42.{counter}.{purge_step}.named")
    with open(next(run.glob("*.9.named")), "ab") as f:
        f.write(b"\x10\x00\x00")


RESUMED_TWICE = {"a": [(step, step * 1.5) for step in range(1, 16)], "b": [(step, -step) for step in range(2, 16, 2)]}


def test_the_reader_equals_tensorboards_on_a_run_resumed_twice(tmp_path):
    write_run_resumed_twice(tmp_path, (0, 1, 2))  # names in the order the files were written
    ours = read_scalars(str(tmp_path), wall_time=True)
    assert ours == accumulator_scalars(tmp_path)
    assert {tag: [(step, value) for step, value, _ in events] for tag, events in ours.items()} == RESUMED_TWICE
    assert read_scalars(str(tmp_path), tags={"b"}) == {"b": RESUMED_TWICE["b"]}


def test_the_reader_orders_event_files_by_when_they_were_opened_not_by_name(tmp_path):
    """Counters 9, 10, 11 sort as text against the order of writing (".10", ".11", ".9"), as they do for a
    process that made nine writers before: TensorBoard's EventAccumulator, which reads files in name order,
    then applies the second purge first and keeps steps the first file logged after it; the reader orders
    them by the wall time of each file's first event and reads the run as it was written."""
    write_run_resumed_twice(tmp_path, (9, 10, 11))
    assert sorted(path.name for path in tmp_path.iterdir())[-1].endswith(".9.None.named")  # first written, last by name
    assert read_scalars(str(tmp_path)) == RESUMED_TWICE
    by_name = {
        tag: [(step, value) for step, value, _ in events] for tag, events in accumulator_scalars(tmp_path).items()
    }
    assert by_name != RESUMED_TWICE


def test_the_reader_equals_tensorboards_on_committed_runs():
    runs = os.path.join(ROOT, "docs", "results", "2M")
    names = ["HalfCheetahBulletEnv-v0__gae__3", "dm_control-cartpole-three_poles-v0__rad__1"]  # resumed, not resumed
    for name in names:
        assert read_scalars(os.path.join(runs, name), wall_time=True) == accumulator_scalars(os.path.join(runs, name))


def test_same_table_allows_the_last_digits_and_nothing_more():
    from conftest import same_table

    old = [{"env": "a", "iqm": "2264.594212086995", "p": "", "n": "nan"}]
    assert same_table([{"env": "a", "iqm": "2264.5942120869953", "p": "", "n": "nan"}], old)
    assert not same_table([{"env": "a", "iqm": "2264.5942", "p": "", "n": "nan"}], old)
    assert not same_table([{"env": "b", "iqm": "2264.594212086995", "p": "", "n": "nan"}], old)
    assert not same_table(old + old, old)


def test_bae_diagnostics_summarise_each_tag_over_the_whole_run_and_its_ends():
    from bae_diagnostics import run_summary

    distance = [0.1 * (i + 1) for i in range(20)]  # 20 updates: the first and last 10% are 2 updates each
    scalars = {f"charts/bae_{name}": [(i, 0.5) for i in range(20)] for name in ("value_gap", "advantage_correlation")}
    scalars["charts/bae_advantage_distance"] = list(enumerate(distance))
    scalars["charts/bae_advantage_sign_flips"] = [(i, 0.1 if i % 2 else 0.3) for i in range(20)]
    scalars["losses/value_loss"] = [(i, 0.02) for i in range(20)]
    summary = run_summary(scalars)
    assert summary["updates"] == 20 and summary["value_gap"] == pytest.approx(0.5)
    assert summary["advantage_distance"] == pytest.approx(1.05) and summary["advantage_sign_flips"] == pytest.approx(
        0.2
    )
    assert summary["distance_first_10pct"] == pytest.approx(0.15) and summary["distance_last_10pct"] == pytest.approx(
        1.95
    )
    assert summary["distance_rms"] == pytest.approx(np.sqrt(np.mean(np.square(distance))))
    assert summary["value_error"] == pytest.approx(0.2)


def test_platforms_lists_each_start_of_each_run_and_says_where_none_was_logged(tmp_path):
    import subprocess
    import sys

    new, old = tmp_path / "runs" / "env__gae__1", tmp_path / "runs" / "env__bae__1"
    writer = SummaryWriter(str(new))
    writer.add_text("hyperparameters", "|param|value|\n|-|-|\n|git_commit|abc123|\n|seed|1|")
    writer.add_text("platform", "cpu Xeon, cpu_capability AVX512, native_bf16 True, device cpu, bf16 True", 0)
    writer.close()
    writer = SummaryWriter(str(new), purge_step=65)  # resumed on another machine
    writer.add_text("platform", "cpu AMD EPYC, cpu_capability AVX2, native_bf16 False, device cpu, bf16 False", 65)
    writer.close()
    writer = SummaryWriter(str(old))  # code from before the platform was logged
    writer.add_scalar("losses/value_loss", 1.0, 64)
    writer.close()
    script = os.path.join(ROOT, "scripts", "platforms.py")
    result = subprocess.run([sys.executable, script, str(tmp_path / "runs")], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert result.stdout.splitlines()[2:] == [
        "| env__bae__1 | not logged |  | not logged |",
        "| env__gae__1 | abc123 | 0 | cpu Xeon, cpu_capability AVX512, native_bf16 True, device cpu, bf16 True |",
        "| env__gae__1 | abc123 | 65 | cpu AMD EPYC, cpu_capability AVX2, native_bf16 False, device cpu, bf16 False |",
    ]
    refused = subprocess.run([sys.executable, script, str(tmp_path / "nowhere")], capture_output=True, text=True)
    assert refused.returncode == 2 and refused.stderr.strip().endswith("is not a folder")


def test_the_figures_legends_stand_beside_the_curves_and_the_test_return_is_drawn_at_its_evaluations():
    """all.png's legends covered Quadruped Run's curves; the test return, played every few updates, was a
    binned staircase."""
    rng = np.random.default_rng(0)
    evaluations = np.arange(4, 41, 4) * 1000.0  # the test levels played every 4 updates of 1,000 steps
    runs = {
        "starpilot": {
            method: {
                seed: {
                    "charts/episodic_return": (np.arange(1, 41) * 1000.0, rng.random(40)),
                    "charts/test_episodic_return": (np.repeat(evaluations, 3), rng.random(30)),
                    "losses/value_loss": (np.arange(1, 41) * 1000.0, rng.random(40)),
                }
                for seed in (1, 2)
            }
            for method in ("gae", "bae")
        }
    }
    panels = {("starpilot", key) for key in ("train_return", "test_return", "value_loss")}
    fig = plot.grid_figure(runs, panels, bins=10)
    assert all(ax.get_legend() is None for ax in fig.get_axes())  # no legend inside a panel
    [row] = fig.subfigs
    assert len(row.legends) == 1 and [t.get_text() for t in row.legends[0].get_texts()] == [
        "GAE-PPO (2)",
        "BAE-PPO (2)",
    ]
    test_panel = next(ax for ax in fig.get_axes() if "test return" in ax.get_title())
    assert "played every 4,000 steps" in test_panel.get_title()
    drawn = [line.get_xdata() for line in test_panel.get_lines()]
    assert all(list(x) == list(evaluations) for x in drawn) and len(drawn) == 2  # one point per evaluation
    plot.plt.close(fig)
    steps, means = plot.evaluation_curve([(np.array([4.0, 4.0, 8.0]), np.array([1.0, 3.0, 5.0]))])
    assert list(steps) == [4.0, 8.0] and means.tolist() == [[2.0, 5.0]]


def test_the_readme_stays_under_its_word_budget():
    words = len(open(os.path.join(ROOT, "README.md")).read().split())
    assert words < 2200, f"README.md has {words} words"
