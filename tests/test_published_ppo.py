"""scripts/published_ppo.py: Procgen runs measured as the published PPO curve is, and compared with it."""

import csv
import os
import subprocess
import sys

import numpy as np
import pytest
from torch.utils.tensorboard import SummaryWriter

from conftest import ROOT

sys.path.insert(0, os.path.join(ROOT, "scripts"))
import published_ppo  # noqa: E402

SCRIPT = os.path.join(ROOT, "scripts", "published_ppo.py")


def test_trailing_means_average_the_last_episodes_ended_by_each_update():
    means = published_ppo.trailing_means([5, 10, 15, 30], [1.0, 2.0, 3.0, 4.0], [3, 10, 20, 30], window=2)
    assert np.isnan(means[0]) and means[1:].tolist() == [1.5, 2.5, 3.5]
    assert published_ppo.trailing_means([30, 5], [4.0, 1.0], [10, 30], window=100).tolist() == [1.0, 2.5]


def test_value_at_averages_the_seven_updates_centred_on_the_step_and_fewer_at_a_runs_end():
    steps, means = np.arange(100, 1001, 100), np.arange(10, dtype=float)
    assert published_ppo.value_at(steps, means, 500) == (4.0, 7)  # updates 1..7 around update 4 (step 500)
    assert published_ppo.value_at(steps, means, 1040) == (7.5, 4)  # the last update and the three before it
    past_the_end, count = published_ppo.value_at(steps, means, 1060)
    assert np.isnan(past_the_end) and count == 0
    with_nan = np.where(means < 3, np.nan, means)
    assert published_ppo.value_at(steps, with_nan, 200) == (3.5, 2)  # updates before any episode are left out


def test_updates_with_episodes_marks_the_updates_by_which_a_new_episode_ended():
    ended = published_ppo.updates_with_episodes([30, 5, 12], [10, 20, 30, 40])
    assert ended.tolist() == [True, True, True, False]
    assert published_ppo.updates_with_episodes([40, 40], [10, 20, 30, 40]).tolist() == [False, False, False, True]


def test_the_figure_draws_the_test_return_at_the_updates_that_played_the_test_levels(tmp_path, monkeypatch):
    for seed in (1, 2):
        write_run(tmp_path / f"starpilot__gae__{seed}", 3.0, 2.0 + seed)
    write_published(tmp_path / "published.csv")
    figures = []
    monkeypatch.setattr(published_ppo.plot.plt, "close", figures.append)
    runs = [str(tmp_path / f"starpilot__gae__{seed}") for seed in (1, 2)]
    published_ppo.main([*runs, "--published", str(tmp_path / "published.csv"), "--figure", str(tmp_path / "f.png")])
    train, test = figures[0].axes
    assert len(train.lines[0].get_xdata()) == 20 and train.get_title() == "starpilot, train levels"
    assert test.lines[0].get_xdata().tolist() == [4000, 8000, 12000, 16000, 20000]  # every fourth update
    assert test.lines[0].get_ydata().tolist() == [3.5] * 5 and test.lines[0].get_marker() == "o"
    assert test.get_title() == "starpilot, test levels\n(our dots: the test levels, played every 4,000 steps)"


def write_run(folder, train_return, test_return, updates=20, per_update=1000):
    """A Procgen-like run: a value loss per update, four training episodes per update, test episodes every
    fourth update, each of constant return."""
    writer = SummaryWriter(str(folder))
    for update in range(1, updates + 1):
        step = update * per_update
        for k in range(4):
            writer.add_scalar("charts/episodic_return", train_return, step - 250 * k)
        if update % 4 == 0:
            writer.add_scalar("charts/test_episodic_return", test_return, step)
        writer.add_scalar("losses/value_loss", 0.1, step)
    writer.close()


PUBLISHED_ROWS = [
    ("starpilot", "train", 10000, 4.5, 0.6, 3.9, 4.4, 5.0),
    ("starpilot", "train", 20000, 6.0, 1.0, 5.5, 6.0, 7.0),
    ("starpilot", "train", 30000, 8.0, 1.0, 7.0, 8.0, 9.0),  # past the runs' end
    ("starpilot", "test", 20000, 1.0, 0.5, 0.8, 1.0, 2.1),
]


def write_published(path):
    with open(path, "w") as f:
        f.write("# a comment line\nenv,split,timesteps,mean_over_3_runs,std_ddof1,run0,run1,run2\n")
        f.writelines(",".join(map(str, row)) + "\n" for row in PUBLISHED_ROWS)


def test_the_table_compares_the_mean_over_seeds_with_the_published_spread_and_range(tmp_path):
    write_run(tmp_path / "starpilot__gae__1", 3.0, 2.0)
    write_run(tmp_path / "starpilot__gae__2", 5.0, 2.0)
    write_published(tmp_path / "published.csv")
    out = tmp_path / "table.csv"
    runs = [str(tmp_path / "starpilot__gae__1"), str(tmp_path / "starpilot__gae__2")]
    published_ppo.main([*runs, "--published", str(tmp_path / "published.csv"), "--csv", str(out), "--figure",
                        str(tmp_path / "f.png")])  # fmt: skip
    rows = {(r["split"], int(r["step"])): r for r in csv.DictReader(open(out))}
    assert set(rows) == {("train", 10000), ("train", 20000), ("test", 20000)}  # nothing past the runs' end
    assert rows["train", 10000]["per_seed"] == "3.00 5.00" and float(rows["train", 10000]["ours_mean"]) == 4.0
    assert (rows["train", 10000]["within_std"], rows["train", 10000]["within_runs"]) == ("True", "True")
    assert (rows["train", 20000]["within_std"], rows["train", 20000]["within_runs"]) == ("False", "False")
    assert rows["train", 20000]["updates"] == "4"  # the run's last update and the three before it
    assert (rows["test", 20000]["within_std"], rows["test", 20000]["within_runs"]) == ("False", "True")
    # Seed against run: 3.0 below the runs' 3.9-5.0 at 10,000 steps, 5.0 within; both below 5.5-7.0 at 20,000.
    counts = [[int(rows["train", step][f"seeds_{where}_runs"]) for where in ("below", "within", "above")]
              for step in (10000, 20000)]  # fmt: skip
    assert counts == [[1, 1, 0], [2, 0, 0]]
    # The gap in standard errors: (4.0 - 4.5) / sqrt(1.0 ** 2 + 0.6 ** 2 / 3), the seeds' 3.0 and 5.0 giving 1.0.
    assert float(rows["train", 10000]["ours_sem"]) == 1.0
    assert float(rows["train", 10000]["gap_in_se"]) == round(-0.5 / (1.0 + 0.36 / 3) ** 0.5, 2)
    assert (tmp_path / "f.png").stat().st_size > 0


@pytest.mark.parametrize(
    "name, message",
    [
        ("starpilot__gae__1", "has no episodes and updates logged yet"),
        ("miner__gae__1", "the published table has no miner (it has starpilot)"),
        ("not_a_run", "is not a run folder named <env>__<method>__<seed>"),
        ("starpilot__ppg__1", "unknown method 'ppg'"),
    ],
)
def test_bad_input_gets_one_error_line(tmp_path, capsys, name, message):
    (tmp_path / name).mkdir()
    write_published(tmp_path / "published.csv")
    with pytest.raises(SystemExit) as exit_status:
        published_ppo.main([str(tmp_path / name), "--published", str(tmp_path / "published.csv")])
    stderr = capsys.readouterr().err
    assert exit_status.value.code == 2 and len(stderr.strip().splitlines()) == 1, stderr
    assert message in stderr


def test_the_command_line_prints_the_table(tmp_path):
    write_run(tmp_path / "starpilot__bae__3", 4.0, 2.0)
    write_published(tmp_path / "published.csv")
    command = [
        sys.executable,
        SCRIPT,
        str(tmp_path / "starpilot__bae__3"),
        "--published",
        str(tmp_path / "published.csv"),
    ]
    result = subprocess.run(command, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    lines = [line.split() for line in result.stdout.splitlines()]
    assert ["starpilot", "bae", "train", "10000", "1", "7", "4.00", "4.50", "+-", "0.60", "std", "runs"] in lines
    assert ["starpilot", "bae", "test", "20000", "1", "4", "2.00", "1.00", "+-", "0.50", "runs"] in lines


def test_runs_short_of_the_first_published_step_get_a_line_saying_so(tmp_path, capsys):
    write_run(tmp_path / "starpilot__gae__1", 3.0, 2.0, updates=5)  # to 5,000 steps; the table starts at 10,000
    write_published(tmp_path / "published.csv")
    published_ppo.main([str(tmp_path / "starpilot__gae__1"), "--published", str(tmp_path / "published.csv")])
    assert capsys.readouterr().out.splitlines()[1:] == [
        "(no row yet: the published table starts at 10,000 steps, and a run here has not reached it)"
    ]


def test_the_committed_published_table_holds_starpilot_train_and_test():
    published = published_ppo.read_published(published_ppo.PUBLISHED)
    assert published["starpilot", "train"][1] == (1000000, 7.33, 0.12, 7.19, 7.4, (7.39, 7.19, 7.4))
    assert published["starpilot", "test"][1][:5] == (1000000, 6.56, 0.54, 6.02, 7.11)
