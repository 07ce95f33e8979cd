"""scripts/sweep.sh and scripts/plot.py."""

import csv
import os
import shutil
import subprocess
import sys
import time

import numpy as np
import pytest
from torch.utils.tensorboard import SummaryWriter

from conftest import ROOT, same_table
from published_ppo import read_published
from tensorboard_logs import read_scalars

SWEEP = os.path.join(ROOT, "scripts", "sweep.sh")
METHODS_LINE = 'METHODS = ("gae", "bae", "rad", "drac")\n'  # what sweep.sh reads from a --code checkout's script


SLOW = pytest.mark.slow


def sweep(*args, check=False, **kwargs):
    """sweep.sh's result; without check, --no-check spares each call the ~3 s its flag check imports."""
    flags = [*args[:1], *([] if check else ["--no-check"]), *args[1:]]
    return subprocess.run(["bash", SWEEP, *flags], capture_output=True, text=True, cwd=ROOT, **kwargs)


@pytest.mark.parametrize(
    "preset,count,script,total",
    [
        ("paper-procgen", 2 * 4 * 3, "ppo_procgen_bae.py", "25000000"),
        ("paper-dmc", 2 * 4 * 10, "ppo_continuous_bae.py", "2000000"),
        ("paper-pybullet", 2 * 4 * 5, "ppo_continuous_bae.py", "2000000"),
    ],
)
def test_dry_run_prints_one_command_per_run(preset, count, script, total):
    result = sweep(preset, "--dry-run")
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()
    assert len(lines) == count and all(script in line and f"--total-timesteps {total}" in line for line in lines)
    assert len({line.split("--run-name ")[1].split()[0] for line in lines}) == count
    assert all("--resume auto" in line for line in lines)


def test_dry_run_options_and_extra_flags():
    result = sweep(
        "paper-dmc", "--dry-run", "--seeds", "2", "--total-timesteps", "300000", "--jobs", "2", "--", "--num-envs", "2"
    )
    lines = result.stdout.strip().splitlines()
    assert len(lines) == 2 * 4 * 2
    assert all("--total-timesteps 300000" in line and line.rstrip().endswith("--num-envs 2") for line in lines)
    threads = max(1, len(os.sched_getaffinity(0)) // 2)  # the cores shared by --jobs 2
    assert all(f"--num-threads {threads} " in line for line in lines)


def test_methods_subset_and_seed_major_order():
    result = sweep(
        "paper-pybullet", "--dry-run", "--envs", "HalfCheetahBulletEnv-v0", "--methods", "gae,bae", "--seeds", "3"
    )
    names = [line.split("--run-name ")[1].split()[0] for line in result.stdout.strip().splitlines()]
    assert names == [f"HalfCheetahBulletEnv-v0__{method}__{seed}" for seed in (1, 2, 3) for method in ("gae", "bae")]
    refused = sweep("smoke", "--methods", "gae,ppo")
    assert refused.returncode == 2 and "unknown method 'ppo'" in refused.stderr


@pytest.mark.parametrize(
    "args,message",
    [
        (["nope"], "unknown preset 'nope'"),
        (["smoke", "--jobs", "0"], "--jobs must be a positive integer"),
        (["smoke", "--frobnicate"], "unknown option '--frobnicate'"),
        (["smoke", "--seeds", "3-1"], "--seeds A-B needs 1 <= A <= B"),
        (["smoke", "--seeds", "x"], "--seeds must be N, A-B or a comma list"),
        (["smoke", "--label", "Bad-1"], "--label must be lower-case"),
        (["smoke", "--code", "/"], "--code / holds no ppo_continuous_bae.py"),
        (["smoke", "--gpus", "1"], "--gpus is a Slurm option"),
        (["smoke", "--time", "1:00:00"], "--time is a Slurm option"),
        (["smoke", "--partition", "p"], "--partition is a Slurm option"),
    ],
)
def test_bad_input(args, message):
    result = sweep(*args)
    assert result.returncode == 2 and message in result.stderr


@pytest.mark.slow
def test_smoke_sweep_runs_in_parallel_and_skips_finished_runs(tmp_path):
    first = sweep("smoke", "--jobs", "2", "--run-dir", str(tmp_path))
    assert first.returncode == 0, first.stdout + first.stderr
    assert first.stdout.count("done    ") == 4 and "all 4 runs of smoke finished" in first.stdout
    for method in ("gae", "bae", "rad", "drac"):
        name = f"dm_control-cartpole-three_poles-v0__{method}__1"
        assert os.path.exists(tmp_path / "logs" / f"{name}.done")
        assert os.listdir(tmp_path / name)
    again = sweep("smoke", "--jobs", "2", "--run-dir", str(tmp_path))
    assert again.returncode == 0 and again.stdout.count("skip    ") == 4 and "start" not in again.stdout


def test_slurm_dry_run_prints_the_job_array_it_would_submit(tmp_path):
    result = sweep(
        "paper-pybullet",
        "--slurm",
        "--dry-run",
        "--run-dir",
        "relative/runs",
        "--cpus",
        "2",
        "--gpus",
        "1",
        "--time",
        "12:00:00",
        "--partition",
        "gpu",
        "--max-running",
        "3",
        "--signal",
        "300",
    )
    assert result.returncode == 0, result.stderr
    job = result.stdout
    for line in [
        "#SBATCH --array=0-39%3",
        "#SBATCH --cpus-per-task=2",
        "#SBATCH --gres=gpu:1",
        "#SBATCH --time=12:00:00",
        "#SBATCH --partition=gpu",
        "#SBATCH --signal=B:USR1@300",
        "#SBATCH --requeue",
        f"#SBATCH --output={ROOT}/relative/runs/logs/slurm-%A_%a.log",
        "export OMP_NUM_THREADS=2 MKL_NUM_THREADS=2",
    ]:
        assert line in job.splitlines(), line
    assert job.count("ppo_continuous_bae.py") == 40 and job.count("--num-threads\\ 2") == 40
    assert f"--run-dir\\ {ROOT}/relative/runs" in job  # paths made absolute
    assert not os.path.exists(os.path.join(ROOT, "relative"))  # nothing written, nothing submitted
    (tmp_path / "sweep.slurm").write_text(job)
    syntax = subprocess.run(["bash", "-n", str(tmp_path / "sweep.slurm")], capture_output=True, text=True)
    assert syntax.returncode == 0, syntax.stderr
    defaults = sweep("paper-pybullet", "--slurm", "--dry-run", "--no-requeue").stdout
    assert "#SBATCH --cpus-per-task=1" in defaults and "#SBATCH --time=48:00:00" in defaults
    assert "#SBATCH --signal=B:USR1@120" in defaults and "#SBATCH --requeue" not in defaults
    assert "#SBATCH --gres" not in defaults and "#SBATCH --array=0-39\n" in defaults


# DrAC has one seed fewer (an unfinished sweep): each method is summarised over its own seeds.
FINALS = {"gae": [10.0, 20.0, 30.0], "bae": [40.0, 50.0, 60.0], "rad": [5.0, 5.0, 5.0], "drac": [1.0, 3.0]}


def write_synthetic_runs(runs_dir):
    """20 episodes per seed: 18 of return 0, then two of the seed's final value. envA also logs test
    episodes, 10 per seed: 9 of return 0, then one of half the final train value."""
    for env in ("envA", "envB"):
        for method, finals in FINALS.items():
            for seed, final in enumerate(finals, start=1):
                writer = SummaryWriter(os.path.join(runs_dir, f"{env}__{method}__{seed}"))
                for episode in range(20):
                    writer.add_scalar("charts/episodic_return", 0.0 if episode < 18 else final, (episode + 1) * 100)
                for episode in range(10 if env == "envA" else 0):
                    writer.add_scalar(
                        "charts/test_episodic_return", 0.0 if episode < 9 else final / 2, (episode + 1) * 200
                    )
                for update in range(1, 5):
                    writer.add_scalar("losses/policy_loss", -0.01 * update, update * 500)
                    writer.add_scalar("losses/value_loss", 1.0 / update, update * 500)
                    sps = 100.0 * seed + 4  # a steady speed, logged at the matching wall times
                    writer.add_scalar("charts/SPS", sps, update * 500, walltime=1.8e9 + update * 500 / sps)
                writer.close()
    os.makedirs(os.path.join(runs_dir, "logs"))  # not a run folder: ignored


def run_plot(runs_dir, out, reps, *flags):
    """scripts/plot.py on runs_dir, writing into out; out."""
    command = [sys.executable, os.path.join(ROOT, "scripts", "plot.py"), str(runs_dir), "--out", str(out)]
    result = subprocess.run([*command, "--reps", str(reps), *flags], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return out


def plot_synthetic_runs(tmp_path, reps):
    """scripts/plot.py on write_synthetic_runs' logs; the output folder."""
    write_synthetic_runs(tmp_path / "runs")
    return run_plot(tmp_path / "runs", tmp_path / "out", reps)


def test_plot_writes_figures_and_a_table_with_the_right_numbers(tmp_path):
    out = plot_synthetic_runs(tmp_path, reps=500)
    for env in ("envA", "envB"):
        for metric in ("train_return", "policy_loss", "value_loss"):
            assert os.path.getsize(out / f"{env}__{metric}.png") > 1000
    assert os.path.getsize(out / "envA__test_return.png") > 1000
    assert not os.path.exists(out / "envB__test_return.png")  # never logged
    assert os.path.getsize(out / "all.png") > 1000
    with open(out / "results.csv") as f:
        rows = {(r["env"], r["return"], r["method"]): r for r in csv.DictReader(f)}
    assert len(rows) == 12 and rows["envA", "train", "drac"]["seeds"] == "2"
    assert ("envB", "test", "gae") not in rows
    for (env, kind, method), row in rows.items():
        finals = [f / 2 for f in FINALS[method]] if kind == "test" else FINALS[method]
        assert float(row["mean"]) == pytest.approx(np.mean(finals))
        assert float(row["std"]) == pytest.approx(np.std(finals, ddof=1))
        assert float(row["iqm"]) == pytest.approx(np.mean(finals))  # 2 or 3 seeds: nothing is trimmed
        assert float(row["iqm_ci_low"]) <= float(row["iqm"]) <= float(row["iqm_ci_high"])
        assert float(row["iqm_ci_low"]) >= min(finals) and float(row["iqm_ci_high"]) <= max(finals)
        # BAE's seeds beat every other method's, GAE's beat RAD's and DrAC's: P is 0 or 1 with no spread.
        assert row["p_over_gae"] == {"gae": "", "bae": "1.0"}.get(method, "0.0")
        assert row["p_over_bae"] == ("" if method == "bae" else "0.0")
        if method != "bae":
            assert row["p_over_bae_ci_low"] == row["p_over_bae_ci_high"] == "0.0"
        assert float(row["sps"]) == pytest.approx(np.mean([100.0 * seed + 4 for seed in range(1, len(finals) + 1)]))
    table = (out / "results.md").read_text()
    lines = {line.split(" | ")[2]: line for line in table.splitlines() if line.startswith("| envA | train |")}
    assert lines["GAE-PPO"].startswith("| envA | train | GAE-PPO | 3 | 20.0 +- 10.0 | 20.0 [")
    assert lines["GAE-PPO"].endswith("] |  | 0.00 [0.00, 0.00] | 204 |")
    assert lines["BAE-PPO"].endswith("] | 1.00 [1.00, 1.00] |  | 204 |")
    assert "| envA | test | GAE-PPO | 3 | 10.0 +- 5.0 | 10.0 [" in table


def test_comparison_tables_per_seed_per_environment_and_aggregated(tmp_path):
    out = plot_synthetic_runs(tmp_path, reps=300)
    with open(out / "seeds.csv") as f:
        seeds = {(r["env"], r["method"], int(r["seed"])): r for r in csv.DictReader(f)}
    assert len(seeds) == 2 * 11
    for (env, method, seed), row in seeds.items():
        final = FINALS[method][seed - 1]
        assert float(row["final"]) == pytest.approx(final)  # the last 2 of 20 episodes
        assert float(row["whole_run_mean"]) == pytest.approx(2 * final / 20)  # 18 zeros, then two finals
        assert float(row["value_loss_mean"]) == pytest.approx(np.mean([1.0 / u for u in range(1, 5)]))
        assert float(row["policy_loss_mean"]) == pytest.approx(-0.025)
        assert float(row["sps"]) == pytest.approx(100.0 * seed + 4)
    with open(out / "comparison.csv") as f:
        rows = {(r["env"], r["score"], r["method"]): r for r in csv.DictReader(f)}
    for env in ("envA", "envB", "all (min-max normalised)"):
        for score in ("final", "whole-run mean"):
            gae, bae = rows[env, score, "gae"], rows[env, score, "bae"]
            # Every BAE seed beats every GAE seed, on every environment: P = 1 with no spread.
            assert (
                float(bae["p_over_gae"]) == float(bae["p_over_gae_ci_low"]) == float(bae["p_over_gae_ci_high"]) == 1.0
            )
            assert (
                float(gae["p_over_bae"]) == float(gae["p_over_bae_ci_low"]) == float(gae["p_over_bae_ci_high"]) == 0.0
            )
            assert gae["p_over_gae"] == bae["p_over_bae"] == ""
            # IQM(method) - IQM(GAE), with the seeds of both resampled independently.
            assert gae["iqm_minus_gae"] == ""
            difference = float(bae["iqm"]) - float(gae["iqm"])
            assert float(bae["iqm_minus_gae"]) == pytest.approx(difference)
            assert float(bae["iqm_minus_gae_ci_low"]) <= difference <= float(bae["iqm_minus_gae_ci_high"])
            width = float(bae["iqm_minus_gae_ci_high"]) - float(bae["iqm_minus_gae_ci_low"])
            assert float(bae["iqm_minus_gae_ci_width_pct"]) == pytest.approx(100 * width / float(gae["iqm"]))
            assert width > 0 and gae["iqm_minus_gae_ci_width_pct"] == ""
            drac = rows[env, score, "drac"]
            assert float(drac["iqm_ci_low"]) <= float(drac["iqm"]) <= float(drac["iqm_ci_high"])
    # The mean losses: every seed of every method logged the same ones, so every P is 0.5 with no spread.
    for score, loss in (("value loss", np.mean([1.0 / u for u in range(1, 5)])), ("policy loss", -0.025)):
        bae = rows["envA", score, "bae"]
        assert float(bae["iqm"]) == pytest.approx(loss) and float(bae["iqm_minus_gae"]) == pytest.approx(0.0)
        assert bae["p_over_gae"] == bae["p_over_gae_ci_low"] == bae["p_over_gae_ci_high"] == "0.5"
    # The aggregate: each environment's finals min-max normalised by all its runs (1 to 60), seeds every
    # environment has (all here); both environments alike, so BAE's IQM is that of its normalised seeds.
    aggregate = rows["all (min-max normalised)", "final", "bae"]
    normalised = (np.array(FINALS["bae"] * 2) - 1.0) / 59.0
    assert int(aggregate["seeds"]) == 3 and int(rows["all (min-max normalised)", "final", "drac"]["seeds"]) == 2
    assert float(aggregate["iqm"]) == pytest.approx(
        np.mean(np.sort(normalised)[1:-1])
    )  # 6 values: the IQM trims one from each end
    text = (out / "comparison.md").read_text()
    assert "| all (min-max normalised) | final | BAE-PPO | 3 |" in text
    # The summary: one row per environment and method, its numbers those of the tables below it.
    bae = rows["envA", "final", "bae"]
    assert f"| envA | BAE-PPO | 3 | 50.0 +- 10.0 | {float(bae['iqm']):.2f} [" in text
    bae_whole = rows["envA", "whole-run mean", "bae"]
    assert (
        f"| {float(bae_whole['iqm']):.2f} [{float(bae_whole['iqm_ci_low']):.2f}, "
        f"{float(bae_whole['iqm_ci_high']):.2f}] | 1.00 [1.00, 1.00] | 0.5208 +- 0.0000 | -0.0250 +- 0.0000 | 204 |"
    ) in text


def test_a_seed_with_no_episodes_yet_keeps_every_seed_row_labelled_right(tmp_path):
    write_synthetic_runs(tmp_path / "runs")
    # GAE seed 2 on envB has logged its updates' losses but no episode (runs of one length: plot.py refuses
    # others, test_run_safety.py).
    for event_file in (tmp_path / "runs" / "envB__gae__2").iterdir():
        event_file.unlink()
    writer = SummaryWriter(str(tmp_path / "runs" / "envB__gae__2"))
    writer.add_scalar("losses/value_loss", 1.0, 2000)
    writer.close()
    out = tmp_path / "out"
    run_plot(str(tmp_path / "runs"), str(out), 100)
    rows = [r for r in csv.DictReader(open(out / "seeds.csv")) if (r["env"], r["method"]) == ("envB", "gae")]
    assert [(int(r["seed"]), float(r["final"])) for r in rows] == [(1, 10.0), (3, 30.0)]
    assert "| envB | GAE-PPO | 3 | 30.0 |" in (out / "comparison.md").read_text()


def test_a_labelled_variant_gets_its_own_rows_colour_and_p_against_gae_and_bae(tmp_path):
    sys.path.insert(0, os.path.join(ROOT, "scripts"))
    import plot

    write_synthetic_runs(tmp_path / "runs")
    for seed, final in enumerate([45.0, 55.0, 65.0], start=1):
        writer = SummaryWriter(str(tmp_path / "runs" / f"envA__bae-authors__{seed}"))
        for episode in range(20):
            writer.add_scalar("charts/episodic_return", 0.0 if episode < 18 else final, (episode + 1) * 100)
        writer.close()
    assert plot.parse_run_name("envA__bae-authors__1") == ("envA", "bae-authors", 1)
    assert plot.parse_run_name("envA__bae-__1") is None and plot.parse_run_name("logs") is None
    with pytest.raises(ValueError, match="run envA__ppo-authors__1: unknown method 'ppo'"):
        plot.parse_run_name("envA__ppo-authors__1")
    assert plot.ordered(["drac", "bae-authors", "gae", "bae"]) == ["gae", "bae", "bae-authors", "drac"]
    out = tmp_path / "out"
    run_plot(str(tmp_path / "runs"), str(out), 200)
    rows = {(r["env"], r["score"], r["method"]): r for r in csv.DictReader(open(out / "comparison.csv"))}
    variant = rows["envA", "final", "bae-authors"]
    assert float(variant["p_over_gae"]) == 1.0  # 45-65 against 10-30
    assert float(variant["p_over_bae"]) == pytest.approx((1 + 2 + 3) / 9)  # 45, 55, 65 against 40, 50, 60
    assert ("envB", "final", "bae-authors") not in rows
    assert ("all (min-max normalised)", "final", "bae-authors") not in rows  # envB has no such runs
    assert "| envA | BAE-AUTHORS-PPO | 3 | 55.0 +- 10.0 |" in (out / "comparison.md").read_text()


def test_grid_rows_hold_only_the_panels_each_environment_has(tmp_path):
    sys.path.insert(0, os.path.join(ROOT, "scripts"))
    import plot

    write_synthetic_runs(tmp_path)
    runs = plot.load_runs(tmp_path)
    panels = [(env, key) for env in runs for key in plot.METRICS if env == "envA" or key != "test_return"]
    rows = plot.grid_figure(runs, panels, bins=5).subfigs
    titles = [[ax.get_title() for ax in row.axes] for row in rows]
    assert titles == [
        ["envA: train return", "envA: test return (dots: the test levels, played every 200 steps)"]
        + ["envA: policy loss", "envA: value loss"],
        ["envB: train return", "envB: policy loss", "envB: value loss"],
    ]
    assert all(ax.axison and ax.lines for row in rows for ax in row.axes)


@SLOW  # plot.py three times over
def test_an_environments_intervals_do_not_depend_on_the_other_environments_and_envs_selects_it(tmp_path):
    write_synthetic_runs(tmp_path / "runs")
    tables, rows = {}, {}
    for name, flags in (("both", ()), ("--envs envB", ("--envs", "envB")), ("envB only", ())):
        if name == "envB only":
            for run in (tmp_path / "runs").glob("envA__*"):
                shutil.rmtree(run)
        out = tmp_path / name
        run_plot(str(tmp_path / "runs"), str(out), 300, *flags)
        rows[name] = {table: list(csv.DictReader(open(out / table))) for table in ("results.csv", "comparison.csv")}
        tables[name] = {table: [r for r in found if r["env"] == "envB"] for table, found in rows[name].items()}
    assert tables["both"] == tables["--envs envB"] == tables["envB only"]
    assert len({r["iqm_ci_low"] for r in tables["both"]["comparison.csv"]}) > 1  # real, varied intervals
    assert rows["--envs envB"] == rows["envB only"]  # no envA rows, no aggregate over one environment
    assert not list((tmp_path / "--envs envB").glob("envA__*.png"))
    assert any(r["env"] == "all (min-max normalised)" for r in rows["both"]["comparison.csv"])


def test_until_gives_a_rounds_numbers_after_its_runs_went_on(tmp_path):
    """Runs continued past a round's budget (a resumed writer adding later steps), read --until the round's last
    step, give the tables of the round itself."""
    write_synthetic_runs(tmp_path / "round")
    shutil.copytree(tmp_path / "round", tmp_path / "continued")
    for run in (tmp_path / "continued").glob("env*"):
        writer = SummaryWriter(str(run), filename_suffix=".continued")
        for step in range(2100, 4001, 100):
            writer.add_scalar("charts/episodic_return", 1000.0 + step, step)
            writer.add_scalar("charts/test_episodic_return", 500.0, step)
            writer.add_scalar("losses/value_loss", 9.0, step)
            writer.add_scalar("charts/SPS", 1.0, step, walltime=1.9e9 + step)
        writer.close()
    sys.path.insert(0, os.path.join(ROOT, "scripts"))
    import plot

    run = "envA__bae__2"
    round_logs, until_logs, later_logs = (
        plot.read_run(str(tmp_path / folder / run), until)
        for folder, until in (("round", None), ("continued", 2000), ("continued", None))
    )
    assert round_logs.keys() == until_logs.keys() == later_logs.keys()
    for tag in round_logs:
        assert np.array_equal(np.asarray(round_logs[tag]), np.asarray(until_logs[tag])), tag
        if tag != "losses/policy_loss":  # the only one the continuation did not log
            assert not np.array_equal(np.asarray(round_logs[tag]), np.asarray(later_logs[tag])), tag
    round_out = run_plot(tmp_path / "round", tmp_path / "round_out", 200)
    until_out = run_plot(tmp_path / "continued", tmp_path / "until_out", 200, "--until", "2000")
    for table in ("results.csv", "comparison.csv", "seeds.csv"):
        round_rows, until_rows = (list(csv.DictReader(open(out / table))) for out in (round_out, until_out))
        assert same_table(round_rows, until_rows), table
    refused = subprocess.run(
        [
            sys.executable,
            os.path.join(ROOT, "scripts", "plot.py"),
            str(tmp_path / "round"),
            "--out",
            "x",
            "--until",
            "0",
        ],
        capture_output=True,
        text=True,
    )
    assert refused.returncode == 2 and refused.stderr.strip().splitlines() == [
        "plot.py: error: --until must be a step of at least 1, got 0"
    ]


def test_plot_refuses_an_environment_the_folder_does_not_have(tmp_path):
    write_synthetic_runs(tmp_path / "runs")
    command = [sys.executable, os.path.join(ROOT, "scripts", "plot.py"), str(tmp_path / "runs")]
    result = subprocess.run(
        [*command, "--out", str(tmp_path / "out"), "--envs", "envB", "envC"], capture_output=True, text=True
    )
    assert result.returncode == 2 and not (tmp_path / "out").exists()
    assert result.stderr.strip().splitlines() == [
        f"plot.py: error: no runs of envC in {tmp_path / 'runs'} (it has envA, envB)"
    ]


def test_a_method_missing_from_one_environment_changes_nothing_in_the_aggregate(tmp_path):
    write_synthetic_runs(tmp_path / "runs")
    for run in (tmp_path / "runs").glob("envA__drac__*"):
        shutil.rmtree(run)
    run_plot(str(tmp_path / "runs"), str(tmp_path / "out"), 300)
    rows = {(r["env"], r["score"], r["method"]): r for r in csv.DictReader(open(tmp_path / "out" / "comparison.csv"))}
    assert ("all (min-max normalised)", "final", "drac") not in rows
    # Both environments are normalised by the GAE, BAE and RAD runs alone (5 to 60), not by envB's DrAC (1 and 3).
    normalised = (np.array(FINALS["bae"] * 2) - 5.0) / 55.0
    bae = rows["all (min-max normalised)", "final", "bae"]
    assert float(bae["iqm"]) == pytest.approx(np.mean(np.sort(normalised)[1:-1]))


def test_run_sps_leaves_out_the_time_between_a_stop_and_a_resume():
    from plot import run_sps

    # 100 SPS to step 3000 (what was logged after that checkpoint is purged when the run resumes from it),
    # then a resume 970 s later: 10 s to start, 200 SPS after. Running time 30 s + 25 s.
    steps = np.array([1000, 2000, 3000, 4000, 5000, 6000])
    wall_times = np.array([10.0, 20.0, 30.0, 1015.0, 1020.0, 1025.0])
    sps = np.array([100.0, 100.0, 100.0, 1000 / 15, 2000 / 20, 3000 / 25])  # each since its process started
    assert run_sps(steps, sps, wall_times) == pytest.approx(6000 / 55)
    assert run_sps(steps[:3], sps[:3], wall_times[:3]) == pytest.approx(100.0)


def test_plot_refuses_a_folder_without_runs(tmp_path):
    result = subprocess.run(
        [sys.executable, os.path.join(ROOT, "scripts", "plot.py"), str(tmp_path), "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2 and "no run folders" in result.stderr


def test_plot_refuses_a_run_of_a_method_the_scripts_do_not_have(tmp_path):
    """A run plot.py cannot place is refused in one line, never dropped from the figures and tables."""
    for name in ("envA__gae__1", "envA__ppo__1", "logs"):
        (tmp_path / name).mkdir()
    result = subprocess.run(
        [sys.executable, os.path.join(ROOT, "scripts", "plot.py"), str(tmp_path), "--out", str(tmp_path / "out")],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2 and result.stderr.strip().splitlines() == [
        "plot.py: error: run envA__ppo__1: unknown method 'ppo' (the training scripts': gae, bae, rad, drac)"
    ]


def test_envs_selects_a_subset_of_the_preset():
    result = sweep("paper-pybullet", "--dry-run", "--envs", "HalfCheetahBulletEnv-v0", "--seeds", "3")
    lines = result.stdout.strip().splitlines()
    assert len(lines) == 4 * 3 and all("--env-id HalfCheetahBulletEnv-v0" in line for line in lines)


@pytest.mark.slow
@pytest.mark.parametrize(
    "runs,tables", [("runs", "."), ("speedup_check", "speedup_check"), ("2M", "2M"), ("procgen_1M", "procgen_1M")]
)
def test_committed_results_regenerate_from_the_committed_logs(tmp_path, runs, tables):
    """Each committed table is what scripts/plot.py makes of the committed event files (RESULTS.md's
    and BENCHMARKS.md's commands)."""
    docs = os.path.join(ROOT, "docs", "results")
    result = subprocess.run(
        [sys.executable, os.path.join(ROOT, "scripts", "plot.py"), os.path.join(docs, runs), "--out", str(tmp_path)],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr
    for name in ("results.csv", "comparison.csv", "seeds.csv"):
        with open(os.path.join(docs, tables, name)) as committed, open(tmp_path / name) as regenerated:
            assert same_table(list(csv.DictReader(regenerated)), list(csv.DictReader(committed))), name


def assert_scripts_remake_the_tables(commands, out, committed, extra=()):
    """Runs each [script under scripts/, *args]; plot.py's and published_ppo.py's tables in out (and the extra
    ones) equal those committed."""
    for script, *args in commands:
        result = subprocess.run([sys.executable, os.path.join(ROOT, "scripts", script), *args], capture_output=True)
        assert result.returncode == 0, result.stderr
    for name in ("results.csv", "comparison.csv", "seeds.csv", "published_ppo.csv", *extra):
        with open(os.path.join(committed, name)) as committed_table, open(os.path.join(out, name)) as regenerated:
            assert same_table(list(csv.DictReader(regenerated)), list(csv.DictReader(committed_table))), name


@pytest.mark.slow
def test_the_procgen_pairs_report_regenerates_from_the_finished_pairs(tmp_path):
    """docs/results/procgen_pairs/report: what plot.py, paper_claims.py and published_ppo.py make of the seeds
    whose GAE and BAE runs have both finished (RESULTS.md's commands); an unfinished run is not in it."""
    pairs = os.path.join(ROOT, "docs", "results", "procgen_pairs")
    finished = {name for name in os.listdir(pairs) if os.path.exists(os.path.join(pairs, name, "model.pt"))}
    seeds = sorted({name.rsplit("__", 1)[1] for name in finished}, key=int)
    pairs_done = [seed for seed in seeds if {f"starpilot__gae__{seed}", f"starpilot__bae__{seed}"} <= finished]
    names = [f"starpilot__{method}__{seed}" for seed in pairs_done for method in ("gae", "bae")]
    runs, out = tmp_path / "runs", tmp_path / "out"
    runs.mkdir()
    for name in names:
        (runs / name).symlink_to(os.path.join(pairs, name))
    with open(os.path.join(pairs, "report", "claims.csv")) as f:  # its sensitivity columns: which pairs left out
        dropped = [c.removeprefix("verdict_without_").replace("_", ",") for c in next(csv.reader(f)) if "without" in c]
    commands = [
        ["plot.py", str(runs), "--out", str(out)],
        ["paper_claims.py", str(out), "--paired", *[arg for seeds in dropped for arg in ("--without", seeds)]],
        ["published_ppo.py", *[str(runs / name) for name in names], "--csv", str(out / "published_ppo.csv")],
    ]
    assert_scripts_remake_the_tables(commands, out, os.path.join(pairs, "report"), ("claims.csv",))


@pytest.mark.slow
def test_the_miner_report_regenerates_from_the_miner_pair(tmp_path):
    """docs/results/procgen_pairs/miner_report: what plot.py and published_ppo.py make of the Miner pair's
    committed runs (RESULTS.md's commands)."""
    pairs = os.path.join(ROOT, "docs", "results", "procgen_pairs")
    runs = [os.path.join(pairs, f"miner__{method}__1") for method in ("gae", "bae")]
    commands = [
        ["plot.py", pairs, "--envs", "miner", "--out", str(tmp_path)],
        ["published_ppo.py", *runs, "--csv", str(tmp_path / "published_ppo.csv")],
    ]
    assert_scripts_remake_the_tables(commands, tmp_path, os.path.join(pairs, "miner_report"))


@pytest.mark.slow
def test_committed_study_tables_regenerate_from_the_committed_logs(tmp_path):
    """docs/results/bae_study/tables: what scripts/bae_study_report.sh makes of the study's committed runs and
    the committed GAE and BAE seeds 1-10 (RESULTS.md's command)."""
    out = tmp_path / "out"
    result = subprocess.run(
        ["bash", os.path.join(ROOT, "scripts", "bae_study_report.sh"), str(out)],
        capture_output=True,
        text=True,
        env={**os.environ, "PYTHON": sys.executable},
    )
    assert result.returncode == 0, result.stderr
    tables = os.path.join(ROOT, "docs", "results", "bae_study", "tables")
    for name in ("comparison.csv", "seeds.csv", "claims.csv", "diagnostics.csv", "dose.csv"):
        with open(os.path.join(tables, name)) as committed, open(out / name) as regenerated:
            assert same_table(list(csv.DictReader(regenerated)), list(csv.DictReader(committed))), name


def test_study_report_refuses_a_missing_or_second_out_folder_in_one_line(tmp_path):
    script = os.path.join(ROOT, "scripts", "bae_study_report.sh")
    for args in ([], [str(tmp_path / "a"), str(tmp_path / "b")], ["--out"]):
        result = subprocess.run(["bash", script, *args], capture_output=True, text=True)
        assert result.returncode == 2 and result.stderr.startswith("bae_study_report.sh: error:"), args
        assert len(result.stderr.splitlines()) == 1 and not os.listdir(tmp_path), args


def test_paper_budget_blocks_run_in_order_on_the_frozen_code_and_unknown_blocks_are_refused(tmp_path):
    script = os.path.join(ROOT, "scripts", "paper_budget.sh")
    frozen = tmp_path / "frozen"
    frozen.mkdir()
    (frozen / "ppo_continuous_bae.py").write_text(METHODS_LINE)
    result = subprocess.run(
        ["bash", script, "--dry-run", "--no-check", "--code", str(frozen), str(tmp_path), "1", "2", "6", "8", "9"],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()
    names = [line.split("--run-name ")[1].split()[0] for line in lines]
    cartpole, cheetah, quadruped = (
        "dm_control-cartpole-three_poles-v0",
        "HalfCheetahBulletEnv-v0",
        "dm_control-quadruped-run-v0",
    )
    assert names == (
        [f"starpilot__{m}__1" for m in ("gae", "bae")]
        + [f"{cheetah}__bae-authors__{s}" for s in range(1, 6)]
        + [f"{cartpole}__drac__4", f"{cartpole}__rad__5", f"{cartpole}__drac__5"]
        + [f"{cheetah}__{m}__{s}" for s in range(1, 6) for m in ("rad", "drac")]
        + [f"{quadruped}__{m}__{s}" for s in range(1, 6) for m in ("rad", "drac")]
        + [f"{cartpole}__bae-{v}__{s}" for s in range(1, 6) for v in ("m4", "wide", "noise")]
    )
    assert all(
        f"{ROOT}/ppo_procgen_bae.py" in line and "--total-timesteps 1000000" in line and "--bf16" in line
        for line in lines[:2]
    )
    assert all(
        f"{frozen}/ppo_continuous_bae.py" in line and "--total-timesteps 2000000" in line and "--save-model" in line
        for line in lines[2:]
    )
    assert all(
        line.rstrip().endswith("--bae-value-target original --aug-low 0.6 --aug-high 1.2") and "--method bae " in line
        for line in lines[2:7]
    )
    variant_flags = ["--bae-num-augs 4", "--aug-low 0.2 --aug-high 1.8", "--aug gaussian_noise --aug-std 1.0"]
    assert all(
        "--method bae " in line and line.rstrip().endswith(variant_flags[i % 3]) for i, line in enumerate(lines[-15:])
    )
    assert all(f"--run-dir {tmp_path} " in line for line in lines)
    assert (
        len(
            subprocess.run(["bash", script, "--dry-run", "--no-check", str(tmp_path)], capture_output=True, text=True)
            .stdout.strip()
            .splitlines()
        )
        == 174  # blocks 1-14
    )
    (frozen / "ppo_procgen_bae.py").write_text(METHODS_LINE)
    block_11 = subprocess.run(
        ["bash", script, "--dry-run", "--no-check", "--code", str(frozen), str(tmp_path), "11"],
        capture_output=True,
        text=True,
    ).stdout.splitlines()
    runs = [f"starpilot__{m}__{s}" for s in range(1, 6) for m in ("gae", "bae")]
    assert [line.split("--run-name ")[1].split()[0] for line in block_11] == runs * 4
    for i, line in enumerate(block_11):  # rounds of 0.5M steps, float32 (the last precision flag wins), on --code
        assert f"{frozen}/ppo_procgen_bae.py" in line and f"--total-timesteps {500000 * (1 + i // 10)} " in line
        assert line.rstrip().endswith(" --no-bf16 --save-model") and "--num-threads 1 " in line
    empty = tmp_path / "empty"
    block_12 = subprocess.run(
        ["bash", script, "--dry-run", "--no-check", "--code", str(frozen), str(tmp_path), "12"],
        capture_output=True,
        text=True,
    ).stdout.splitlines()
    assert [line.split("--run-name ")[1].split()[0] for line in block_12] == [
        f"{cartpole}__bae-diag__1",
        f"{cheetah}__bae-diag__1",
    ]
    assert all(line.rstrip().endswith("--save-model") and "--method bae " in line for line in block_12)
    block_13 = subprocess.run(
        ["bash", script, "--dry-run", "--no-check", "--code", str(frozen), str(tmp_path), "13"],
        capture_output=True,
        text=True,
    ).stdout.splitlines()
    assert [line.split("--run-name ")[1].split()[0] for line in block_13] == runs  # seed pairs, in seed order
    for line in block_13:  # to 1M steps on --code, the script's precision, a checkpoint every update
        assert f"{frozen}/ppo_procgen_bae.py" in line and "--total-timesteps 1000000 " in line and "bf16" not in line
        assert line.rstrip().endswith("--save-model --checkpoint-every 1") and "--num-threads 1 " in line
    refused = subprocess.run(["bash", script, str(empty), "1", "15"], capture_output=True, text=True)
    assert refused.returncode == 2 and "unknown block '15'" in refused.stderr and not empty.exists()


def test_paper_budget_block_14_runs_pairs_6_to_10_then_miner_and_keeps_a_float32_pair_in_float32(tmp_path):
    frozen = tmp_path / "frozen"
    frozen.mkdir()
    for script in ("ppo_continuous_bae.py", "ppo_procgen_bae.py"):
        (frozen / script).write_text(METHODS_LINE)
    (tmp_path / "runs" / "logs").mkdir(parents=True)
    (tmp_path / "runs" / "logs" / "starpilot__gae__7.log").write_text("precision: float32 (cpu, native bf16: False)\n")
    script = os.path.join(ROOT, "scripts", "paper_budget.sh")
    result = subprocess.run(
        ["bash", script, "--dry-run", "--no-check", "--code", str(frozen), str(tmp_path / "runs"), "14"],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr
    lines = result.stdout.strip().splitlines()
    names = [line.split("--run-name ")[1].split()[0] for line in lines]
    pairs = [f"starpilot__{m}__{seed}" for seed in range(6, 11) for m in ("gae", "bae")]
    assert names == [*pairs, "miner__gae__1", "miner__bae__1"]
    pinned = [name for name, line in zip(names, lines) if "--no-bf16" in line.split()]
    assert pinned == ["starpilot__gae__7", "starpilot__bae__7"]  # the pair whose GAE run began in float32
    assert all("--save-model --checkpoint-every 1" in line and "--total-timesteps 1000000" in line for line in lines)


def test_paper_budget_lanes_run_every_run_once_two_at_a_time_without_waiting_at_a_block_end(tmp_path):
    # A stand-in for python that logs its run's start and end around a 2 s sleep (long beside a loaded machine's
    # process starts).
    fake = tmp_path / "fake_python"
    fake.write_text(
        '#!/usr/bin/env bash\nname=$(echo "$*" | sed "s/.*--run-name \\([^ ]*\\).*/\\1/")\n'
        'echo "start $name $(date +%s.%N)" >> "$FAKE_CALLS"\nsleep 2\n'
        'echo "end $name $(date +%s.%N)" >> "$FAKE_CALLS"\n'
    )
    fake.chmod(0o755)
    frozen = tmp_path / "frozen"
    frozen.mkdir()
    (frozen / "ppo_continuous_bae.py").write_text(METHODS_LINE)
    env = {**os.environ, "PYTHON": str(fake), "FAKE_CALLS": str(tmp_path / "calls")}
    script = os.path.join(ROOT, "scripts", "paper_budget.sh")
    result = subprocess.run(
        ["bash", script, "--code", str(frozen), str(tmp_path / "runs"), "2", "4"],
        capture_output=True,
        text=True,
        env=env,
    )
    assert result.returncode == 0, result.stdout + result.stderr
    events = [line.split() for line in (tmp_path / "calls").read_text().splitlines()]
    starts = {name: float(t) for kind, name, t in events if kind == "start"}
    ends = {name: float(t) for kind, name, t in events if kind == "end"}
    cheetah = [f"HalfCheetahBulletEnv-v0__bae-authors__{s}" for s in range(1, 6)]
    quadruped = [f"dm_control-quadruped-run-v0__bae-authors__{s}" for s in range(1, 6)]
    assert len(events) == 2 * 10 and set(starts) == set(cheetah + quadruped)  # each run once
    assert all((tmp_path / "runs" / "logs" / f"{name}.done").exists() for name in starts)
    running = [sum(starts[n] <= starts[m] < ends[n] for n in starts) for m in starts]
    assert max(running) == 2  # two at a time, never more
    # Block 2 has 5 runs: its last one shares the cores with block 4's first, not with an idle core.
    assert min(starts[n] for n in quadruped) < ends[cheetah[-1]]


@pytest.mark.parametrize("seeds,expected", [("3", [1, 2, 3]), ("6-8", [6, 7, 8]), ("2,5", [2, 5])])
def test_seeds_as_a_count_a_range_or_a_list(seeds, expected):
    result = sweep("smoke", "--dry-run", "--methods", "gae", "--seeds", seeds)
    names = [line.split("--run-name ")[1].split()[0] for line in result.stdout.strip().splitlines()]
    assert names == [f"dm_control-cartpole-three_poles-v0__gae__{s}" for s in expected]
    assert all(f"--seed {s} " in line for s, line in zip(expected, result.stdout.strip().splitlines()))


def test_a_label_names_a_variant_and_code_picks_the_training_scripts(tmp_path):
    (tmp_path / "ppo_continuous_bae.py").write_text(METHODS_LINE)
    result = sweep(
        "smoke",
        "--dry-run",
        "--methods",
        "bae",
        "--label",
        "authors",
        "--code",
        str(tmp_path),
        "--",
        "--aug-low",
        "0.6",
    )
    assert result.returncode == 0, result.stderr
    line = result.stdout.strip()
    assert "--run-name dm_control-cartpole-three_poles-v0__bae-authors__1 " in line
    assert f"{tmp_path}/ppo_continuous_bae.py --env-id" in line and "--method bae " in line


def test_the_methods_are_the_training_scripts_own(tmp_path):
    """sweep.sh's methods are the METHODS of the --code checkout's script: a method added there is swept."""
    (tmp_path / "ppo_continuous_bae.py").write_text('METHODS = ("gae", "new")\n')
    every = sweep("smoke", "--dry-run", "--no-check", "--code", str(tmp_path))
    assert [line.split(" --method ")[1].split()[0] for line in every.stdout.splitlines()] == ["gae", "new"]
    refused = sweep("smoke", "--dry-run", "--no-check", "--code", str(tmp_path), "--methods", "bae")
    assert refused.returncode == 2 and "unknown method 'bae' (choose from: gae new)" in refused.stderr


def test_a_run_started_again_appends_to_its_log(tmp_path):
    # A stand-in for python: the first call of each run fails (as a stopped run would), the second finishes.
    fake = tmp_path / "fake_python"
    fake.write_text(
        '#!/usr/bin/env bash\nmark="$FAKE_MARKS/$(echo "$*" | md5sum | cut -c1-8)"\n'
        'if [ -e "$mark" ]; then echo "second part"; else touch "$mark"; echo "first part"; exit 1; fi\n'
    )
    fake.chmod(0o755)
    (tmp_path / "marks").mkdir()
    env = {**os.environ, "PYTHON": str(fake), "FAKE_MARKS": str(tmp_path / "marks")}
    run_dir = tmp_path / "runs"
    first = sweep("smoke", "--methods", "gae", "--run-dir", str(run_dir), env=env)
    assert first.returncode == 1 and "FAILED" in first.stdout
    again = sweep("smoke", "--methods", "gae", "--run-dir", str(run_dir), env=env)
    assert again.returncode == 0, again.stdout + again.stderr
    log = (run_dir / "logs" / "dm_control-cartpole-three_poles-v0__gae__1.log").read_text()
    assert log == "first part\nsecond part\n"


def test_two_sweeps_on_one_run_folder_run_each_run_once(tmp_path):
    # A stand-in for python that takes 3 s: the second sweep starts while the first holds every run's lock.
    fake = tmp_path / "fake_python"
    fake.write_text('#!/usr/bin/env bash\necho "$*" >> "$FAKE_CALLS"\nsleep 3\n')
    fake.chmod(0o755)
    env = {**os.environ, "PYTHON": str(fake), "FAKE_CALLS": str(tmp_path / "calls")}
    run_dir = tmp_path / "runs"
    command = ["bash", SWEEP, "smoke", "--no-check", "--jobs", "4", "--run-dir", str(run_dir)]
    first = subprocess.Popen(command, stdout=subprocess.PIPE, text=True, cwd=ROOT, env=env)
    while not (tmp_path / "calls").exists() or len((tmp_path / "calls").read_text().splitlines()) < 4:
        assert first.poll() is None
        time.sleep(0.05)
    second = sweep("smoke", "--jobs", "4", "--run-dir", str(run_dir), env=env)
    assert second.returncode == 0, second.stderr
    assert second.stdout.count("(running in another sweep)") == 4 and "start" not in second.stdout
    assert "is running 4 of these runs" in second.stdout
    assert first.wait() == 0 and first.stdout.read().count("done    ") == 4
    assert len((tmp_path / "calls").read_text().splitlines()) == 4  # each of the 4 runs ran once
    third = sweep("smoke", "--jobs", "4", "--run-dir", str(run_dir), env=env)
    assert third.stdout.count("(finished)") == 4 and "all 4 runs of smoke finished" in third.stdout


def write_event_file(path, last_step):
    """A real event file at path (its records checksummed, as collect_runs.sh reads them) logging updates to
    last_step."""
    folder = path.parent / f".writer-{path.name}"
    writer = SummaryWriter(str(folder))
    writer.add_scalar("losses/value_loss", 0.5, last_step)
    writer.close()
    [written] = os.listdir(folder)
    os.replace(folder / written, path)
    folder.rmdir()


def test_collect_runs_copies_the_event_files_and_logs_of_finished_runs_only(tmp_path):
    run_dir, dest = tmp_path / "runs", tmp_path / "dest"
    for name, finished in (("env__gae__1", True), ("env__bae__1", False)):
        (run_dir / name / "checkpoints").mkdir(parents=True)
        write_event_file(run_dir / name / "events.out.tfevents.1.host", 1000)
        (run_dir / name / "checkpoints" / "latest.pt").write_text("checkpoint")
        (run_dir / name / "model.pt").write_text("final model")
        (run_dir / "logs").mkdir(exist_ok=True)
        (run_dir / "logs" / f"{name}.log").write_text(f"stdout of {name}")
        if finished:
            (run_dir / "logs" / f"{name}.done").touch()
    script = os.path.join(ROOT, "scripts", "collect_runs.sh")
    for _ in range(2):  # collecting again replaces what is there
        result = subprocess.run(["bash", script, str(run_dir), str(dest)], capture_output=True, text=True)
        assert result.returncode == 0, result.stderr
        assert result.stdout == "env__gae__1\n"
    assert sorted(os.listdir(dest)) == ["env__gae__1"]
    assert sorted(os.listdir(dest / "env__gae__1")) == ["events.out.tfevents.1.host", "model.pt", "train.log"]
    assert (dest / "env__gae__1" / "train.log").read_text() == "stdout of env__gae__1"
    refused = subprocess.run(["bash", script, str(tmp_path / "nowhere"), str(dest)], capture_output=True, text=True)
    assert refused.returncode == 2 and "no sweep logs" in refused.stderr


def test_collect_runs_keeps_the_newest_checkpoint_of_unfinished_runs_and_restores_a_lost_run_folder(tmp_path):
    """A sweep's state survives a machine laid anew: --unfinished keeps each unfinished run's newest checkpoint
    (and only it) beside its logs; --restore puts the runs back so the sweep skips the finished ones and
    resumes the others; a run finished since loses its kept checkpoint."""
    run_dir, dest, again = tmp_path / "runs", tmp_path / "dest", tmp_path / "again"
    (run_dir / "logs").mkdir(parents=True)
    for name, updates in (("env__gae__1", (9, 10)), ("env__bae__1", (99, 100))):
        (run_dir / name / "checkpoints").mkdir(parents=True)
        write_event_file(run_dir / name / "events.out.tfevents.1.host", 1000)
        (run_dir / "logs" / f"{name}.log").write_text(f"stdout of {name}")
        for update in updates:
            (run_dir / name / "checkpoints" / f"update_{update:06d}.pt").write_text(f"update {update}")
    (run_dir / "env__gae__1" / "model.pt").write_text("final model")
    (run_dir / "logs" / "env__gae__1.done").write_text("1000000\n")
    script = os.path.join(ROOT, "scripts", "collect_runs.sh")
    result = subprocess.run(["bash", script, "--unfinished", str(run_dir), str(dest)], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    assert sorted(result.stdout.splitlines()) == ["env__bae__1 (unfinished: update_000100.pt)", "env__gae__1"]
    assert sorted(os.listdir(dest / "env__bae__1")) == ["checkpoints", "events.out.tfevents.1.host", "train.log"]
    assert os.listdir(dest / "env__bae__1" / "checkpoints") == ["update_000100.pt"]
    assert sorted(os.listdir(dest / "env__gae__1")) == ["events.out.tfevents.1.host", "model.pt", "train.log"]

    restored = subprocess.run(["bash", script, "--restore", str(dest), str(again)], capture_output=True, text=True)
    assert restored.returncode == 0, restored.stderr
    assert sorted(restored.stdout.splitlines()) == [
        "restored env__bae__1 (resumes from update_000100.pt)",
        "restored env__gae__1 (finished)",
    ]
    assert sorted(os.listdir(again / "logs")) == ["env__bae__1.log", "env__gae__1.done", "env__gae__1.log"]
    assert (again / "logs" / "env__bae__1.log").read_text() == "stdout of env__bae__1"
    assert (again / "env__bae__1" / "checkpoints" / "update_000100.pt").read_text() == "update 100"
    assert sorted(os.listdir(again / "env__bae__1")) == ["checkpoints", "events.out.tfevents.1.host"]
    kept = subprocess.run(["bash", script, "--restore", str(dest), str(again)], capture_output=True, text=True)
    assert kept.stdout.count("kept    ") == 2  # a run folder already there is never overwritten

    (run_dir / "logs" / "env__bae__1.done").write_text("1000000\n")  # it finishes: its kept checkpoint goes
    (run_dir / "env__bae__1" / "model.pt").write_text("final model")
    subprocess.run(["bash", script, "--unfinished", str(run_dir), str(dest)], check=True, capture_output=True)
    assert sorted(os.listdir(dest / "env__bae__1")) == ["events.out.tfevents.1.host", "model.pt", "train.log"]


@pytest.mark.skipif(not os.path.isdir(os.path.join(ROOT, ".git")), reason="needs the git checkout")
def test_git_commits_the_kept_checkpoints_of_the_procgen_pairs_and_no_other():
    """What collect_runs.sh --unfinished keeps of a pair run is committed (docs/results/.gitignore lets it
    through); every other checkpoint under docs/results stays out of git."""
    pairs = "docs/results/procgen_pairs/starpilot__gae__9/checkpoints/update_000012.pt"
    others = ["docs/results/2M/env__gae__1/checkpoints/update_000012.pt", "docs/results/procgen_pairs/x/other.pt"]
    result = subprocess.run(["git", "-C", ROOT, "check-ignore", pairs, *others], capture_output=True, text=True)
    assert result.stdout.split() == others


def test_results_md_quotes_the_committed_per_task_table():
    """docs/RESULTS.md's per-task table at 2M steps is comparison.md's first table, row for row."""
    with open(os.path.join(ROOT, "docs", "results", "2M", "comparison.md")) as f:
        lines = f.read().splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith("|"))
    end = next(i for i in range(start, len(lines)) if not lines[i].startswith("|"))
    with open(os.path.join(ROOT, "docs", "RESULTS.md")) as f:
        assert "\n".join(lines[start:end]) in f.read()


def results_md_table(heading):
    """The rows of the tables in docs/RESULTS.md's subsection under heading: first cell -> the other cells."""
    with open(os.path.join(ROOT, "docs", "RESULTS.md")) as f:
        section = f.read().split(heading)[1].split("\n### ")[0]
    cells = [line.strip("| ").split(" | ") for line in section.splitlines() if line[:2] == "| "]
    return {row[0]: row[1:] for row in cells}


def test_results_md_quotes_the_procgen_pairs_seeds_table():
    """docs/RESULTS.md's Procgen per-seed rows, running times and BAE - GAE table per pair are report/seeds.csv's
    values, to the digits printed."""
    with open(os.path.join(ROOT, "docs", "results", "procgen_pairs", "report", "seeds.csv")) as f:
        seeds = {(row["method"], int(row["seed"])): row for row in csv.DictReader(f)}
    pairs = sorted({seed for _, seed in seeds})
    rows = results_md_table("### Seed by seed")
    columns = {  # seeds.csv's column: RESULTS.md's row, the decimals printed
        "final": ("train return, last 10% of the episodes", 2),
        "test_final": ("test return (full distribution), last 10% of the episodes", 2),
        "whole_run_mean": ("train return, mean of all episodes (early sample efficiency)", 2),
        "test_whole_run_mean": ("test return (full distribution), mean of all its episodes", 2),
        "value_loss_mean": ("value loss, mean over the updates", 4),
        "policy_loss_mean": ("policy loss, mean over the updates", 4),
    }
    for column, (row, decimals) in columns.items():
        values = [float(seeds[method, seed][column]) for seed in pairs for method in ("gae", "bae")]
        assert rows[row] == [f"{value:.{decimals}f}" for value in values], row
    hours = [999_424 / float(seeds[method, seed]["sps"]) / 3600 for seed in pairs for method in ("gae", "bae")]
    assert rows["running time (999,424 steps over the SPS in `report/seeds.csv`)"] == [f"{h:.2f} h" for h in hours]
    for seed in pairs:
        gaps = [float(seeds["bae", seed][column]) - float(seeds["gae", seed][column]) for column in columns]
        assert rows[f"{seed}"] == [f"{gap:+.{d}f}" for gap, (_, d) in zip(gaps, columns.values())], f"pair {seed}"


def test_results_md_quotes_the_procgen_pairs_claims_table():
    """docs/RESULTS.md's Procgen answer table is report/claims.csv's rows (paper_claims.py --paired --without ...,
    a verdict column per --without), to the digits printed."""
    with open(os.path.join(ROOT, "docs", "results", "procgen_pairs", "report", "claims.csv")) as f:
        claims = list(csv.DictReader(f))
    with open(os.path.join(ROOT, "docs", "RESULTS.md")) as f:
        section = f.read().split("## The Procgen comparison")[1].split("### The answer")[1].split("\n### ")[0]
    table = [line.strip("| ").split(" | ") for line in section.splitlines() if line.startswith("| BAE")]
    names = {"final return": "final train return", "whole-run mean return": "whole-run mean train return"}

    def interval(r, estimate, low, high):
        return f"{float(r[estimate]):+.1f}% [{float(r[low]):+.1f}%, {float(r[high]):+.1f}%]"

    expected = [
        [
            r["claim"].removesuffix(" on Procgen"),
            names.get(r["score"], r["score"]),
            r["pairs"],
            "1M steps",
            interval(r, "difference_pct", "difference_pct_ci_low", "difference_pct_ci_high"),
            interval(r, "paired_mean_pct", "paired_bootstrap_ci_low", "paired_bootstrap_ci_high"),
            interval(r, "paired_mean_pct", "paired_t_ci_low", "paired_t_ci_high"),
            f"{float(r['sign_flip_p']):.3g}",
            f"{float(r['detectable_pct']):.1f}%",
            r["verdict"],
            *[r[column] for column in r if column.startswith("verdict_without_")],
        ]
        for r in claims
    ]
    assert table == expected


SIDES_OF_THE_PUBLISHED_RUNS = {"below": "below", "within": "inside", "above": "above"}  # published_ppo.csv: RESULTS


@pytest.mark.parametrize(
    "report,section", [("report", "### Against the published PPO"), ("miner_report", "### Miner: a learning check")]
)
def test_results_md_quotes_the_published_ppo_tables(report, section):
    """docs/RESULTS.md's tables against the published PPO are the report's published_ppo.csv (ours: mean +- its
    standard error and each seed where there are several, and where the seeds lie against the published runs)
    and the published table's mean +- std [range of its runs], to the digits printed."""
    with open(os.path.join(ROOT, "docs", "results", "procgen_pairs", report, "published_ppo.csv")) as f:
        rows = list(csv.DictReader(f))
    published = read_published(os.path.join(ROOT, "docs", "results", "published", "procgen_ppo_easy200.csv"))
    table = results_md_table(section)
    env = rows[0]["env"]
    columns = [(step, split) for split in ("train", "test") for step in (500_000, 1_000_000)]
    assert table[env] == [f"{step / 1e6:g}M {split}" for step, split in columns]
    for method in ("gae", "bae"):
        cells = {(int(r["step"]), r["split"]): r for r in rows if r["method"] == method}
        expected = []
        for column in columns:
            r = cells[column]
            spread = f" +- {float(r['ours_sem']):.2f} ({r['per_seed'].replace(' ', ', ')})" * (int(r["seeds"]) > 1)
            counts = [(r[f"seeds_{side}_runs"], word) for side, word in SIDES_OF_THE_PUBLISHED_RUNS.items()]
            where = ", ".join(f"{n} {word}" for n, word in counts if n != "0")
            expected.append(f"{float(r['ours_mean']):.2f}{spread}; {where}")
        assert table[f"{method.upper()}-PPO"] == expected, method
    points = {(split, point[0]): point for split in ("train", "test") for point in published[env, split]}
    assert table["published PPO, mean +- std [range of the 3 runs]"] == [
        "{1:.2f} +- {2:.2f} [{3:.2f}, {4:.2f}]".format(*points[split, step]) for step, split in columns
    ]


@pytest.mark.parametrize(
    "args,message",
    [
        # These import the training script (a few seconds each): slow.
        pytest.param(["paper-dmc", "--envs", "NoSuchEnv-v0"], "unknown environment id 'NoSuchEnv-v0'", marks=SLOW),
        pytest.param(
            ["paper-procgen", "--envs", "dm_control/quadruped-run-v0"],
            "invalid choice: 'dm_control/quadruped-run-v0'",
            marks=SLOW,
        ),
        pytest.param(["paper-dmc", "--seeds", "1", "--", "--bogus"], "unrecognized arguments: --bogus", marks=SLOW),
        pytest.param(
            ["paper-dmc", "--seeds", "1", "--", "--clip-coef", "-1"], "--clip-coef: must be in (0, 10]", marks=SLOW
        ),
        (["paper-dmc", "--methods", "gae,gae", "--seeds", "1"], "is listed twice"),
        (["paper-dmc", "--seeds", "1,1", "--methods", "bae"], "is listed twice"),
    ],
)
def test_bad_runs_are_refused_in_one_line_before_the_dry_run_prints_or_anything_runs(args, message, tmp_path):
    for mode in (["--dry-run"], ["--run-dir", str(tmp_path / "runs")]):
        result = sweep(*args[:1], *mode, *args[1:], check=True)
        assert result.returncode == 2 and result.stdout == "", (mode, result.stdout)
        assert len(result.stderr.strip().splitlines()) == 1 and message in result.stderr, (mode, result.stderr)
    assert not (tmp_path / "runs").exists()


def test_a_sweep_with_a_larger_total_continues_its_finished_runs_and_skips_them_at_the_same_total(tmp_path):
    fake = tmp_path / "fake_python"  # a stand-in for python that notes each run's total
    fake.write_text('#!/usr/bin/env bash\necho "$*" | grep -o -- "--total-timesteps [0-9]*" >> "$FAKE_CALLS"\n')
    fake.chmod(0o755)
    env = {**os.environ, "PYTHON": str(fake), "FAKE_CALLS": str(tmp_path / "calls")}
    run_dir = tmp_path / "runs"
    for total in ("128", "256", "256", "128"):
        result = sweep("smoke", "--jobs", "2", "--run-dir", str(run_dir), "--total-timesteps", total, env=env)
        assert result.returncode == 0, result.stderr
    lines = (tmp_path / "calls").read_text().splitlines()  # 4 runs at 128, continued once to 256, then skipped
    assert lines.count("--total-timesteps 128") == 4 and lines.count("--total-timesteps 256") == 4, lines
    markers = sorted(run_dir.glob("logs/*.done"))
    assert len(markers) == 4 and all(m.read_text().strip() == "256" for m in markers)
    markers[0].write_text("")  # a marker written before totals were kept: finished at any total
    sweep("smoke", "--jobs", "2", "--run-dir", str(run_dir), "--total-timesteps", "512", env=env)
    assert (tmp_path / "calls").read_text().splitlines().count("--total-timesteps 512") == 3


def test_event_files_of_one_second_are_read_in_the_order_their_writers_opened_them(tmp_path):
    """A run resumed within the second it started in (the tests' short runs) writes a second event file whose
    name differs only by the writer counter: ".11" must be read after ".9", where a text sort puts it first."""
    first = SummaryWriter(str(tmp_path / "a"))
    for step in (1, 2):
        first.add_scalar("x", step, step)
    first.close()
    resumed = SummaryWriter(str(tmp_path / "b"), purge_step=3)  # as a resumed run opens it
    for step in (3, 4):
        resumed.add_scalar("x", step * 10, step)
    resumed.close()
    run = tmp_path / "run"
    run.mkdir()
    for folder, counter in (("a", 9), ("b", 11)):
        (name,) = os.listdir(tmp_path / folder)
        os.rename(tmp_path / folder / name, run / f"events.out.tfevents.1797486159.vm.32709.{counter}")
    assert read_scalars(str(run))["x"] == [(1, 1.0), (2, 2.0), (3, 30.0), (4, 40.0)]
