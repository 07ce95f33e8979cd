"""No run can overwrite, mix or silently corrupt another: a used run folder is written only by a resume from its
checkpoint, sweeps cannot mislabel or mix runs, checkpoints are verified before use, and a full disk or a bad
input is one line (issue 40's table, row by row)."""

import errno
import glob
import hashlib
import math
import os
import signal
import struct
import subprocess
import sys
import time
import zipfile

import numpy as np
import pytest

import ppo_continuous_bae
from conftest import ROOT, read_scalars

SCRIPT = os.path.join(ROOT, "ppo_continuous_bae.py")
SWEEP = os.path.join(ROOT, "scripts", "sweep.sh")
TINY = ["--env-id", "dm_control/cartpole-three_poles-v0", "--num-steps", "64", "--num-minibatches", "2"]
TINY += ["--update-epochs", "1", "--no-compile", "--checkpoint-every", "1"]


def train(run_dir, total, *flags):
    command = [sys.executable, SCRIPT, *TINY, "--total-timesteps", str(total), "--run-dir", str(run_dir)]
    return subprocess.run([*command, "--run-name", "run", *flags], capture_output=True, text=True)


def digests(folder):
    return {
        path: hashlib.sha256(open(path, "rb").read()).hexdigest()
        for path in glob.glob(os.path.join(folder, "**"), recursive=True)
        if os.path.isfile(path)
    }


def one_line(result, *parts):
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 2 and len(lines) == 1, result.stderr
    assert all(part in lines[0] for part in parts), lines[0]
    return lines[0]


@pytest.mark.slow
def test_a_fresh_start_into_a_used_run_folder_is_refused_and_replace_run_moves_the_old_run_aside(tmp_path):
    assert train(tmp_path, 64 * 3, "--save-model").returncode == 0
    before = digests(tmp_path / "run")
    refused = train(tmp_path, 64 * 4, "--learning-rate", "1e-3")  # another run, same --run-name
    one_line(refused, f"{tmp_path / 'run'} holds a run's files", "--resume auto", "--replace-run")
    assert digests(tmp_path / "run") == before
    replaced = train(tmp_path, 64 * 2, "--learning-rate", "1e-3", "--replace-run")
    assert replaced.returncode == 0 and "--replace-run: the run that was in" in replaced.stdout, replaced.stderr
    [aside] = glob.glob(str(tmp_path / "run.replaced-*"))
    assert digests(aside) == {path.replace(str(tmp_path / "run"), aside): d for path, d in before.items()}
    assert [s for s, _ in read_scalars(str(tmp_path / "run"))["losses/value_loss"]] == [64, 128]


@pytest.mark.slow
def test_resume_auto_without_a_usable_checkpoint_never_restarts_into_the_folder(tmp_path):
    """Killed before its first checkpoint, or both checkpoints damaged: --resume auto refuses (it used to start
    afresh in the same folder, logging every step twice)."""
    assert train(tmp_path / "a", 64 * 2).returncode == 0
    for path in glob.glob(str(tmp_path / "a" / "run" / "checkpoints" / "*.pt")):
        with open(path, "r+b") as f:
            f.truncate(100)
    refused = train(tmp_path / "a", 64 * 2, "--resume", "auto")
    assert "trying an older one" in refused.stderr
    assert refused.returncode == 2 and "--resume found no usable checkpoint in it" in refused.stderr.splitlines()[-1]
    (tmp_path / "b" / "run").mkdir(parents=True)  # a run killed before its first checkpoint: event files only
    (tmp_path / "b" / "run" / "events.out.tfevents.1.host").write_bytes(b"")
    one_line(train(tmp_path / "b", 64 * 2, "--resume", "auto"), "--resume found no usable checkpoint in it")


def test_checkpoints_kept_are_the_newest_two_by_update_number_up_to_the_one_written(tmp_path):
    class Writer:
        def flush(self):
            pass

    folder = tmp_path / "checkpoints"
    folder.mkdir()
    for update in (2, 10, 1000000):  # a branch this run replaces (10), and a number past six digits
        (folder / f"update_{update:06d}.pt").write_bytes(b"old")
    path = ppo_continuous_bae.write_checkpoint(str(folder), 3, {"x": 1}, Writer())
    assert sorted(os.listdir(folder)) == ["update_000002.pt", "update_000003.pt"] and path.endswith("000003.pt")


@pytest.mark.slow
def test_a_flipped_byte_in_a_checkpoint_is_refused_and_resume_falls_back_to_the_older_one(tmp_path):
    assert train(tmp_path, 64 * 3).returncode == 0
    older, newest = sorted(glob.glob(str(tmp_path / "run" / "checkpoints" / "*.pt")))
    with zipfile.ZipFile(newest) as archive:  # a byte inside a stored tensor, not in the zip's headers
        info = next(i for i in archive.infolist() if "/data/" in i.filename and i.file_size > 64)
    with open(newest, "r+b") as f:
        f.seek(info.header_offset + 26)  # the local header's name and extra lengths, then the data
        name_length, extra_length = struct.unpack("<HH", f.read(4))
        f.seek(info.header_offset + 30 + name_length + extra_length + 40)
        byte = f.read(1)
        f.seek(-1, os.SEEK_CUR)
        f.write(bytes([byte[0] ^ 0x10]))
    with pytest.raises(ppo_continuous_bae.CheckpointError, match="is corrupt \\(CRC check failed"):
        ppo_continuous_bae.load_checkpoint(newest)
    evaluate = [sys.executable, os.path.join(ROOT, "scripts", "evaluate.py"), newest]
    one_line(subprocess.run(evaluate, capture_output=True, text=True), "CRC check failed")
    resumed = train(tmp_path, 64 * 3, "--resume", "auto")
    assert resumed.returncode == 0, resumed.stderr
    assert "CRC check failed" in resumed.stderr and "trying an older one" in resumed.stderr
    assert f"after update {int(os.path.basename(older)[7:13])}" in resumed.stdout


@pytest.mark.slow
def test_a_checkpoint_shaped_file_with_missing_or_misshaped_state_is_one_line(tmp_path):
    import torch

    assert train(tmp_path, 64 * 2, "--save-model").returncode == 0
    good = ppo_continuous_bae.load_checkpoint(sorted(glob.glob(str(tmp_path / "run" / "checkpoints" / "*.pt")))[-1])
    wrong = {k: v * 0 + 1 if k.endswith("weight") else v for k, v in good["agent"].items()}
    wrong["critic.0.weight"] = torch.zeros(3, 3)
    cases = {
        "no_rng": ({k: v for k, v in good.items() if k != "rng"}, "is incomplete"),
        "text_iteration": ({**good, "iteration": "2"}, "is incomplete"),
        "empty_agent": ({**good, "agent": {}}, "does not fit this run"),
        "wrong_shapes": ({**good, "agent": wrong}, "does not fit this run"),
    }
    for name, (state, message) in cases.items():
        path = tmp_path / f"{name}.pt"
        torch.save(state, path)
        one_line(train(tmp_path / name, 64 * 2, "--resume", str(path), "--run-name", "x"), message)
    evaluate = [sys.executable, os.path.join(ROOT, "scripts", "evaluate.py")]
    for name in ("empty_agent", "wrong_shapes"):
        model = tmp_path / f"{name}_model.pt"
        statistics = {"mean": np.zeros(11), "var": np.ones(11)}  # Cartpole Three Poles' observations
        torch.save({"args": good["args"], "agent": cases[name][0]["agent"], "obs_rms": statistics}, model)
        result = subprocess.run([*evaluate, str(model), "--episodes", "1"], capture_output=True, text=True)
        assert result.returncode == 1 and result.stderr.strip().splitlines() == [
            f"evaluate.py: error: {model}'s agent does not fit its environment (RuntimeError)"
        ], result.stderr
    video = subprocess.run(
        [*evaluate, str(tmp_path / "run" / "model.pt"), "--video", str(tmp_path)], capture_output=True, text=True
    )
    one_line(video, "is a folder")


def test_idle_flags_the_seed_range_and_an_empty_run_name_are_refused_before_anything_runs(monkeypatch, capsys):
    from conftest import usage_error_lines

    builders = [(ppo_continuous_bae, "make_vector_env")]
    cases = [
        (["--method", "gae", "--bae-num-augs", "5"], "--bae-num-augs is for --method bae"),
        (["--method", "rad", "--drac-coef", "5"], "--drac-coef is for --method drac"),
        (["--method", "gae", "--aug", "gaussian_noise"], "--aug does nothing with --method gae"),
        (["--method", "gae", "--aug-low", "0.1"], "--aug-low does nothing with --method gae"),
        (["--video-max-steps", "10"], "--video-max-steps does nothing without --capture-video"),
        (["--seed", "4294967295", "--num-envs", "2"], "the seeds the run derives from it"),
        (["--run-name", ""], "--run-name '': give a folder name"),
        (["--ent-coef", "1e30"], "argument --ent-coef: must be in [0, 1000]"),
        (["--num-threads", "18446744073709551616"], "argument --num-threads: must be in [1, 1024]"),
        (["--learnig-rate", "3"], "unrecognized arguments: --learnig-rate 3; did you mean --learning-rate?"),
    ]
    for flags, message in cases:
        err = usage_error_lines(ppo_continuous_bae.main, flags, monkeypatch, capsys, builders)
        assert len(err) == 1 and message in err[0], (flags, err)


@pytest.mark.slow
def test_a_budget_that_is_no_whole_number_of_rollouts_says_how_many_steps_run(tmp_path):
    result = train(tmp_path, 64 * 2 + 10)
    assert (
        result.returncode == 0 and "--total-timesteps 138 is not a whole number of rollouts: 128 steps" in result.stdout
    )
    tensorboard = ppo_continuous_bae.shown(os.path.join(sys.prefix, "bin", "tensorboard"))  # runs as printed
    assert result.stdout.splitlines()[-1] == (
        f"TensorBoard logs: {tmp_path / 'run'} (to view them: {tensorboard} --logdir {tmp_path / 'run'})"
    )


@pytest.mark.slow
def test_a_full_disk_while_the_logs_are_written_is_one_line_and_keeps_the_last_checkpoint(tmp_path, monkeypatch):
    """Simulated: the event writer's thread fails with ENOSPC after the first checkpoint."""
    code = (
        "import errno, sys; sys.path.insert(0, sys.argv[1]); import ppo_continuous_bae as m\n"
        "from tensorboard.summary.writer import event_file_writer as w\n"
        "write, calls = w._AsyncWriter.write, [0]\n"
        "def full(self, data):\n"
        "    calls[0] += 1\n"
        "    if calls[0] > 60: raise OSError(errno.ENOSPC, 'No space left on device')\n"
        "    return write(self, data)\n"
        "w._AsyncWriter.write = full\n"
        "m.main_with_full_disk_in_one_line(sys.argv[2:])\n"
    )
    flags = [*TINY, "--total-timesteps", str(64 * 30), "--run-dir", str(tmp_path), "--run-name", "run"]
    result = subprocess.run([sys.executable, "-c", code, ROOT, *flags], capture_output=True, text=True)
    assert result.returncode == 1 and result.stderr.strip().splitlines() == [
        "ppo_continuous_bae.py: error: the disk is full (No space left on device); the run stopped, its last good "
        "checkpoint is kept"
    ], result.stderr
    assert glob.glob(str(tmp_path / "run" / "checkpoints" / "update_*.pt"))


def fake_python(tmp_path, seconds):
    """A stand-in for python that notes its run and sleeps; on SIGINT or SIGTERM it exits as a run does (130,
    143). Python, as the real runs: a shell cannot trap the SIGINT that a background job starts ignoring."""
    fake = tmp_path / "fake_python"
    fake.write_text(
        f"#!{sys.executable}\n"
        "import os, re, signal, sys, time\n"
        "signal.signal(signal.SIGINT, lambda *_: sys.exit(130))\n"
        "signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))\n"
        "with open(os.environ['FAKE_CALLS'], 'a') as f:\n"
        "    f.write(re.search(r'--run-name (\\S+)', ' '.join(sys.argv)).group(1) + '\\n')\n"
        f"time.sleep({seconds})\n"
    )
    fake.chmod(0o755)
    return {**os.environ, "PYTHON": str(fake), "FAKE_CALLS": str(tmp_path / "calls")}


@pytest.mark.parametrize(
    "flag",
    [
        "--method",
        "--seed",
        "--env-id",
        "--run-name",
        "--run-dir",
        "--total-timesteps",
        "--resume",
        "--meth",
        "--run-name=x",
    ],
)
def test_the_sweep_refuses_a_flag_after_the_separator_that_it_sets_itself(flag, tmp_path):
    result = subprocess.run(
        ["bash", SWEEP, "smoke", "--no-check", "--dry-run", "--", flag, "1"], capture_output=True, text=True
    )
    assert result.returncode == 2 and "is set by the sweep for each run" in result.stderr, result.stderr


@pytest.mark.parametrize("option,value", [("--methods", "gae,"), ("--methods", "gae,,bae"), ("--envs", ",x")])
def test_the_sweep_refuses_an_empty_entry_in_a_list(option, value):
    result = subprocess.run(
        ["bash", SWEEP, "smoke", "--no-check", "--dry-run", option, value], capture_output=True, text=True
    )
    assert result.returncode == 2 and len(result.stderr.strip().splitlines()) == 1 and "empty entry" in result.stderr


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_a_signal_to_the_sweep_stops_it_marks_its_runs_stopped_and_starts_no_new_one(sig, tmp_path):
    env = fake_python(tmp_path, 30)
    run_dir = tmp_path / "runs"
    command = ["bash", SWEEP, "smoke", "--no-check", "--jobs", "2", "--seeds", "3", "--run-dir", str(run_dir)]
    sweep = subprocess.Popen(
        command,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),  # as in a terminal, whatever pytest's
    )
    deadline = time.time() + 60
    while not (tmp_path / "calls").exists() or len((tmp_path / "calls").read_text().split()) < 2:
        assert time.time() < deadline and sweep.poll() is None
        time.sleep(0.1)
    time.sleep(0.5)
    os.killpg(sweep.pid, sig)
    out, err = sweep.communicate(timeout=60)
    assert sweep.returncode == 130, (out, err)
    assert "no new run starts" in out and sum(line.startswith("stopped ") for line in out.splitlines()) == 2, out
    assert "FAILED" not in out
    assert len((tmp_path / "calls").read_text().split()) == 2  # of the 12 runs, only the two running ones started
    assert not glob.glob(str(run_dir / "logs" / "*.failed"))


def test_the_sweep_moves_a_run_that_never_reached_a_checkpoint_aside_and_starts_it_afresh(tmp_path):
    env = fake_python(tmp_path, 0)
    run_dir = tmp_path / "runs"
    partial = run_dir / "dm_control-cartpole-three_poles-v0__gae__1"
    partial.mkdir(parents=True)
    (partial / "events.out.tfevents.1.host").write_text("a run killed before its first checkpoint")
    result = subprocess.run(
        ["bash", SWEEP, "smoke", "--no-check", "--methods", "gae", "--run-dir", str(run_dir)],
        capture_output=True,
        text=True,
        env=env,
    )
    assert result.returncode == 0, result.stderr
    [aside] = glob.glob(str(run_dir / "dm_control-cartpole-three_poles-v0__gae__1.partial-*"))
    assert os.listdir(aside) == ["events.out.tfevents.1.host"]
    log = (run_dir / "logs" / "dm_control-cartpole-three_poles-v0__gae__1.log").read_text()
    assert f"no checkpoint to resume: the partial run moved to {aside}" in log


def test_plot_refuses_an_unreadable_event_file_and_out_of_range_options_in_one_line(tmp_path):
    plot = [sys.executable, os.path.join(ROOT, "scripts", "plot.py")]
    run = tmp_path / "runs" / "env__gae__1"
    run.mkdir(parents=True)
    event_file = run / "events.out.tfevents.1.host"
    from crc32c import crc32c

    from tensorboard_logs import masked_crc

    length, data = struct.pack("<Q", 10), b"\xff" * 10  # a record whose checksums hold, but not an Event
    checksum = lambda b: struct.pack("<I", masked_crc(crc32c(b)))  # noqa: E731
    event_file.write_bytes(length + checksum(length) + data + checksum(data))
    (tmp_path / "a_file").write_text("")
    cases = [
        ([], "is not a readable TensorBoard event file"),
        (["--bins", "0"], "--bins must be in"),
        (["--final-fraction", "nan"], "--final-fraction must be in (0, 1]"),
        (["--final-fraction", "0"], "--final-fraction must be in (0, 1]"),
        (["--reps", "0"], "--reps must be in"),
    ]
    for flags, message in cases:
        result = subprocess.run(
            [*plot, str(tmp_path / "runs"), "--out", str(tmp_path / "out"), *flags], capture_output=True, text=True
        )
        assert result.returncode == 2 and result.stderr.strip().splitlines() == [result.stderr.strip()], result.stderr
        assert message in result.stderr, (flags, result.stderr)
    result = subprocess.run(
        [*plot, str(tmp_path / "runs"), "--out", str(tmp_path / "a_file")], capture_output=True, text=True
    )
    assert result.returncode == 2 and "is a file, not a folder" in result.stderr
    event_file.write_bytes(b"")  # readable, but holds nothing to draw
    result = subprocess.run(
        [*plot, str(tmp_path / "runs"), "--out", str(tmp_path / "out")], capture_output=True, text=True
    )
    assert result.returncode == 2 and result.stderr.strip().splitlines() == [
        f"plot.py: error: {run} logs none of charts/episodic_return, charts/test_episodic_return, "
        "losses/policy_loss, losses/value_loss"
    ]


@pytest.mark.slow
def test_a_compiled_run_keeps_its_compile_cache_under_its_cpu_capability_and_trains(tmp_path):
    """inductor's cache does not key its kernels by ATEN_CPU_CAPABILITY: the scripts give each capability its own
    folder, so a run under another dispatch never loads the kernels built for this CPU's own. A compiled DrAC run
    under the DEFAULT dispatch writes its kernels into DEFAULT alone, and trains."""
    import torch

    env = {k: v for k, v in os.environ.items() if k != "TORCHINDUCTOR_CACHE_DIR"}
    env |= {"TMPDIR": str(tmp_path), "USER": "tester", "ATEN_CPU_CAPABILITY": "default"}
    compiled = [f for f in TINY if f != "--no-compile"]
    command = [sys.executable, SCRIPT, *compiled, "--method", "drac", "--total-timesteps", "128"]
    result = subprocess.run(
        [*command, "--run-dir", str(tmp_path), "--run-name", "run"], capture_output=True, text=True, env=env
    )
    assert result.returncode == 0, result.stderr[-2000:]
    caches = os.listdir(tmp_path / "torchinductor_tester")  # beside inductor's shared headers
    native = torch.backends.cpu.get_cpu_capability()
    assert "DEFAULT" in caches and (native == "DEFAULT" or native not in caches), caches
    scalars = read_scalars(str(tmp_path / "run"))
    assert [step for step, _ in scalars["losses/drac_policy_reg"]] == [64, 128]
    assert all(math.isfinite(v) for _, v in scalars["losses/value_loss"])


def test_make_says_which_python_it_needs_when_the_one_it_finds_is_another(tmp_path):
    fake = tmp_path / "python3"
    fake.write_text('#!/bin/sh\ncase "$1" in --version) echo "Python 3.10.12" ;; *) exit 1 ;; esac\n')
    fake.chmod(0o755)
    make = ["make", "-C", ROOT, "setup", f"PYTHON={fake}", f"VENV={tmp_path / 'venv'}"]
    result = subprocess.run(make, capture_output=True, text=True)
    assert result.returncode != 0 and not (tmp_path / "venv").exists()
    assert f"make: the project needs Python 3.11 (the README's); {fake} is Python 3.10.12" in result.stdout


def test_a_full_disk_while_a_video_is_written_is_one_line_and_leaves_no_partial_file(tmp_path, monkeypatch):
    import imageio_ffmpeg
    import numpy as np

    class Env:
        metadata = {"render_fps": 10}
        unwrapped = None

        def reset(self, seed=None):
            return np.zeros(2), {}

        def render(self):
            return np.zeros((8, 8, 3), np.uint8)

        def step(self, action):
            return np.zeros(2), 0.0, False, False, {}

    def full_disk(path, *args, **kwargs):  # ffmpeg's writer, failing as it does on a full disk
        open(path, "wb").close()
        yield
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(imageio_ffmpeg, "write_frames", full_disk)
    path = tmp_path / "episode.mp4"
    with pytest.raises(SystemExit) as stop:
        ppo_continuous_bae.record_episode(Env(), lambda obs: 0, str(path), seed=0)
    assert (
        str(stop.value)
        == f"ppo_continuous_bae.py: error: could not write the video {path}: [Errno 28] No space left on device"
    )
    assert os.listdir(tmp_path) == []


def test_a_full_disk_while_plot_writes_is_one_line(tmp_path, monkeypatch, capsys):
    import plot

    run = tmp_path / "runs" / "env__gae__1"
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(run))
    for step in (64, 128):
        writer.add_scalar("charts/episodic_return", 1.0, step)
    writer.close()

    def full(runs, args):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "out" / "all.png"))

    monkeypatch.setattr(plot, "write_outputs", full)
    monkeypatch.setattr(
        sys, "argv", ["plot.py", str(tmp_path / "runs"), "--out", str(tmp_path / "out"), "--workers", "1"]
    )
    with pytest.raises(SystemExit) as stop:
        plot.main()
    assert stop.value.code == 1
    out = tmp_path / "out"
    assert capsys.readouterr().err.strip().splitlines() == [
        f"plot.py: error: could not write to {out}: No space left on device ({out / 'all.png'})"
    ]


# One run folder, one writer, one run; nothing read silently wrong.


def event_file_with_returns(folder, returns):
    """A run folder whose one event file logs charts/episodic_return and losses/value_loss; the file's path."""
    from torch.utils.tensorboard import SummaryWriter

    writer = SummaryWriter(str(folder))
    for step, value in enumerate(returns, start=1):
        writer.add_scalar("charts/episodic_return", value, step)
        writer.add_scalar("losses/value_loss", 0.5, step)
    writer.close()
    [path] = glob.glob(str(folder / "events.out.tfevents.*"))
    return path


def record_offsets(path):
    """The byte offset of each record of an event file."""
    data, offsets, offset = open(path, "rb").read(), [], 0
    while offset < len(data):
        offsets.append(offset)
        offset += 12 + struct.unpack_from("<Q", data, offset)[0] + 4
    return offsets


def flip_bit(path, byte, bit=0):
    data = bytearray(open(path, "rb").read())
    data[byte] ^= 1 << bit
    open(path, "wb").write(bytes(data))


@pytest.mark.parametrize("where", ["value", "length", "first header"])
def test_event_files_are_read_with_their_checksums_and_a_bad_record_is_one_line(tmp_path, where):
    """A flipped bit in a logged value, in a record's length or in the file's first header: the reader stops at
    that record, naming the file and its offset, and every reader of event files says so in one line (the
    reader used to read 20.21 as 5.9e-38, drop the rest of the file, or fail with a MemoryError)."""
    from tensorboard_logs import EventFileError

    run = tmp_path / "runs" / "starpilot__bae__1"
    path = event_file_with_returns(run, [20.21, 29.78, 10.21, 15.0])
    offsets = record_offsets(path)
    target = {"value": offsets[-3], "length": offsets[3], "first header": 0}[where]
    byte = {"value": target + 12 + struct.unpack_from("<Q", open(path, "rb").read(), target)[0] - 2}.get(
        where, target + 2 if where == "length" else target + 7
    )
    flip_bit(path, byte, bit=6)
    with pytest.raises(EventFileError, match=rf"{path}: the record at byte {target} fails its (length|data) checksum"):
        read_scalars(str(run))
    for script, *args in [
        ("plot.py", str(tmp_path / "runs"), "--out", str(tmp_path)),
        ("published_ppo.py", str(run)),
        ("bae_diagnostics.py", str(run)),
        ("platforms.py", str(run)),
    ]:
        command = [sys.executable, os.path.join(ROOT, "scripts", script), *args]
        one_line(subprocess.run(command, capture_output=True, text=True), f"{script}: error:", f"byte {target} fails")


def test_the_checked_reader_reads_an_intact_file_as_tensorboard_does(tmp_path):
    path = event_file_with_returns(tmp_path, [20.21, 29.78])
    assert [round(v, 2) for _, v in read_scalars(str(tmp_path))["charts/episodic_return"]] == [20.21, 29.78]
    with open(path, "ab") as f:  # a record cut short at the end, as a writer killed mid-record leaves it
        f.write(b"\x05\x00\x00")
    assert len(read_scalars(str(tmp_path))["charts/episodic_return"]) == 2


def tiny_run(run_dir, name, total, *flags):
    """A tiny run with a constant learning rate, so that a resume may extend its budget."""
    command = [
        sys.executable,
        SCRIPT,
        *TINY,
        "--no-anneal-lr",
        "--total-timesteps",
        str(total),
        "--run-dir",
        str(run_dir),
    ]
    return subprocess.run([*command, "--run-name", name, *flags], capture_output=True, text=True)


@pytest.mark.slow
def test_a_resume_from_another_runs_checkpoint_never_writes_into_a_used_folder(tmp_path):
    """Runs A (seed 1) and B (seed 2) finished: resuming A's checkpoint under B's name is refused, B unchanged to
    the byte (it used to replace B's checkpoints with seed 1's state and append seed 1's steps to its log); into
    a new folder it resumes."""
    for name, seed in (("A", "1"), ("B", "2")):
        assert tiny_run(tmp_path, name, 64 * 3, "--seed", seed).returncode == 0
    before = digests(tmp_path / "B")
    resume = ["--seed", "1", "--resume", str(tmp_path / "A" / "checkpoints" / "update_000003.pt")]
    refused = tiny_run(tmp_path, "B", 64 * 4, *resume)
    one_line(refused, f"{tmp_path / 'B'} holds another run's files", f"({tmp_path / 'A'})")
    assert digests(tmp_path / "B") == before
    elsewhere = tiny_run(tmp_path, "A-longer", 64 * 4, *resume)
    assert elsewhere.returncode == 0 and "after update 3" in elsewhere.stdout, elsewhere.stderr


@pytest.mark.slow
def test_one_run_at_a_time_writes_a_run_folder(tmp_path):
    """Two starts at the same moment into one folder: one runs, the other is refused in one line (both used to
    run, every step logged twice); a folder whose lock another process holds is refused and left as it was."""
    import fcntl

    command = [sys.executable, SCRIPT, *TINY, "--no-anneal-lr", "--total-timesteps", "128", "--run-dir", str(tmp_path)]
    starts = [subprocess.Popen([*command, "--run-name", "run", "--seed", s], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True) for s in ("1", "2")]  # fmt: skip
    results = [(start.wait(), start.stderr.read()) for start in starts]
    assert sorted(code for code, _ in results) == [0, 2], results
    [refusal] = [err for code, err in results if code == 2]
    assert len(refusal.strip().splitlines()) == 1 and ("is in use" in refusal or "holds a run's files" in refusal)
    assert len(glob.glob(str(tmp_path / "run" / "events.out.tfevents.*"))) == 1
    assert tiny_run(tmp_path, "held", 64 * 2).returncode == 0
    before = digests(tmp_path / "held")
    holder = os.open(tmp_path / "held", os.O_RDONLY)
    fcntl.flock(holder, fcntl.LOCK_EX)
    try:
        held = tiny_run(tmp_path, "held", 64 * 3, "--resume", "auto")
    finally:
        os.close(holder)
    one_line(held, f"{tmp_path / 'held'} is in use: another run holds its lock")
    assert digests(tmp_path / "held") == before
    assert tiny_run(tmp_path, "held", 64 * 3, "--resume", "auto").returncode == 0  # the lock went with its holder


@pytest.mark.slow
def test_resume_auto_takes_the_highest_update_whatever_the_file_times(tmp_path):
    """A copy without -t gives files new times: touching update 2 used to make --resume auto go on from it and
    drop update 3."""
    assert tiny_run(tmp_path, "run", 64 * 3).returncode == 0
    os.utime(tmp_path / "run" / "checkpoints" / "update_000002.pt")
    resumed = tiny_run(tmp_path, "run", 64 * 4, "--resume", "auto")
    assert resumed.returncode == 0 and "after update 3" in resumed.stdout, resumed.stdout + resumed.stderr


def test_every_part_of_a_run_name_stays_inside_the_run_dir_and_system_folders_are_refused(tmp_path):
    escape = subprocess.run(
        [sys.executable, SCRIPT, *TINY, "--total-timesteps", "64", "--run-dir", str(tmp_path / "runs"),
         "--exp-name", "x/../../escape"], capture_output=True, text=True,
    )  # fmt: skip
    one_line(escape, "--exp-name 'x/../../escape': give a folder name")
    assert not os.listdir(tmp_path)
    for folder in ("/dev", "/proc/self", "/sys"):
        one_line(tiny_run(folder, "run", 64), f"--run-dir {folder}: a system folder")


def test_plot_refuses_two_runs_of_one_seed_and_names_runs_of_other_lengths(tmp_path):
    """plot.py used to take one of two folders of one (env, method, seed) with no word, and to pool runs of
    different lengths in one row."""
    env = "dm_control-cartpole-three_poles-v0"
    plot = [sys.executable, os.path.join(ROOT, "scripts", "plot.py"), str(tmp_path / "runs"), "--out", str(tmp_path)]
    event_file_with_returns(tmp_path / "runs" / f"{env}__bae__1", [1.0, 2.0, 3.0, 4.0])
    event_file_with_returns(tmp_path / "runs" / f"{env}__ppo_continuous_bae__bae__1__1700000000", [1.0, 2.0])
    line = one_line(subprocess.run(plot, capture_output=True, text=True), f"two runs of {env} bae seed 1")
    assert f"{env}__bae__1 and {env}__ppo_continuous_bae__bae__1__1700000000" in line
    os.rename(
        tmp_path / "runs" / f"{env}__ppo_continuous_bae__bae__1__1700000000",
        tmp_path / "runs" / f"{env}__gae__1",
    )
    line = one_line(subprocess.run(plot, capture_output=True, text=True), f"the runs of {env} differ in length")
    assert "(bae seed 1: 4, gae seed 1: 2 steps)" in line and line.endswith("with --until 2"), line
    comparable = subprocess.run([*plot, "--until", "2"], capture_output=True, text=True)
    assert comparable.returncode == 0, comparable.stderr


@pytest.mark.parametrize(
    "seeds, message",
    [
        (["--seeds", "1-1000000"], "4000000 runs (1 environments x 4 methods x 1000000 seeds): more than --max-runs"),
        (["--seeds", "4294967295"], "more than --max-runs 10000"),
        (["--seeds", "1,99999999999999999999"], "seed 99999999999999999999 is outside ppo_continuous_bae.py's range"),
        (
            ["--seeds", "4294967296-4294967297"],
            "seed 4294967296 is outside ppo_continuous_bae.py's range [0, 4294967296)",
        ),
        (
            ["--seeds", "1-3", "--max-runs", "11"],
            "12 runs (1 environments x 4 methods x 3 seeds): more than --max-runs 11",
        ),
    ],
)
def test_the_sweeps_seeds_are_in_the_scripts_range_and_its_size_bounded(tmp_path, seeds, message):
    """Seeds past the script's range used to pass the sweep's check and fail at each run's start, and a huge
    --seeds ran for minutes before anything was said."""
    command = ["bash", SWEEP, "smoke", *seeds, "--dry-run", "--no-check", "--run-dir", str(tmp_path)]
    one_line(subprocess.run(command, capture_output=True, text=True, timeout=60), "sweep.sh: error:", message)
    assert not os.listdir(tmp_path)


@pytest.mark.slow
def test_the_sweep_skips_a_finished_run_only_if_it_ran_the_sweeps_settings(tmp_path):
    """A finished run used to be skipped whatever the sweep's flags, and a marker restored empty by
    collect_runs.sh made a run of another length 'finished'. Now the sweep stops before anything runs, naming
    the run and the flags that differ, and an empty marker is filled from the run's own files."""
    runs, kept = tmp_path / "runs", tmp_path / "kept"
    sweep = ["bash", SWEEP, "smoke", "--methods", "gae", "--seeds", "1", "--run-dir", str(runs)]
    assert subprocess.run(sweep, capture_output=True, text=True).returncode == 0
    before = digests(runs)
    other = subprocess.run([*sweep, "--", "--learning-rate", "0.5"], capture_output=True, text=True)
    line = one_line(other, "dm_control-cartpole-three_poles-v0__gae__1 is marked finished but ran other settings")
    assert "--learning-rate 0.5 (checkpoint: 0.0003)" in line and digests(runs) == before
    collect = os.path.join(ROOT, "scripts", "collect_runs.sh")
    for args in ([str(runs), str(kept)], ["--restore", str(kept), str(tmp_path / "restored")]):
        assert subprocess.run(["bash", collect, *args], capture_output=True).returncode == 0
    restored = [*sweep[:-1], str(tmp_path / "restored")]
    marker = tmp_path / "restored" / "logs" / "dm_control-cartpole-three_poles-v0__gae__1.done"
    assert marker.read_text() == ""  # collect_runs.sh keeps no model of a run without --save-model
    shorter = subprocess.run([*restored, "--total-timesteps", "64"], capture_output=True, text=True)
    one_line(shorter, "is marked finished but ran other settings: --total-timesteps 64 (checkpoint: 128", "event files")
    same = subprocess.run(restored, capture_output=True, text=True)
    assert same.returncode == 0 and "skip    dm_control-cartpole-three_poles-v0__gae__1 (finished)" in same.stdout
    assert marker.read_text() == "128\n"


@pytest.mark.slow
def test_collect_runs_never_replaces_a_newer_copy_with_an_older_one(tmp_path):
    """Collecting a run at update 6 and then an older copy of it at update 2 used to leave update 2."""
    collect = os.path.join(ROOT, "scripts", "collect_runs.sh")
    for sweep, updates in (("newer", 6), ("older", 2)):
        assert tiny_run(tmp_path / sweep, "run", 64 * updates).returncode == 0
        (tmp_path / sweep / "logs").mkdir()
        (tmp_path / sweep / "logs" / "run.done").write_text(f"{64 * updates}\n")
    kept = tmp_path / "kept"
    assert subprocess.run(["bash", collect, str(tmp_path / "newer"), str(kept)], capture_output=True).returncode == 0
    before = digests(kept)
    older = subprocess.run(["bash", collect, str(tmp_path / "older"), str(kept)], capture_output=True, text=True)
    assert older.returncode == 0, older.stderr
    assert (
        f"kept    run in {kept}: its copy there is further on (step 384) than {tmp_path / 'older'}'s (step 128)"
        in older.stdout
    )
    assert digests(kept) == before


@pytest.mark.slow
def test_a_crafted_checkpoint_is_checked_in_full_before_anything_is_restored(tmp_path, capsys):
    """Optimiser-state lists too short, a broadcastable optimiser state and a negative global_step used to
    resume; a resumed run stopped by non-finite parameters named no checkpoint ('last good checkpoint: None')."""
    import torch

    assert tiny_run(tmp_path, "run", 64 * 2).returncode == 0
    path = str(tmp_path / "run" / "checkpoints" / "update_000002.pt")
    good = ppo_continuous_bae.load_checkpoint(path)
    adam = good["adam"]
    cases = {
        "short": ({**good, "adam": {**adam, "exp_avg": adam["exp_avg"][:-1]}}, "adam['exp_avg'] is a list of"),
        "broadcast": (
            {**good, "adam": {**adam, "exp_avg_sq": [torch.zeros(()), *adam["exp_avg_sq"][1:]]}},
            "adam['exp_avg_sq'][0] is torch.float32 (), not torch.float32",
        ),
        "negative_step": ({**good, "global_step": -128}, "global_step -128 is not 2 updates of the run's batch"),
        "rng": ({**good, "rng": {**good["rng"], "torch": good["rng"]["torch"][:10]}}, "rng['torch'] is torch.uint8"),
    }
    for name, (state, message) in cases.items():
        torch.save(state, tmp_path / f"{name}.pt")
        refused = tiny_run(tmp_path / name, "x", 64 * 3, "--resume", str(tmp_path / f"{name}.pt"))
        one_line(refused, "the checkpoint's state does not fit this run:", message)
        assert not os.path.exists(tmp_path / name / "x")
    # A state that fits but sends the parameters to nan (a negative second moment): the stop names the checkpoint.
    diverging = {**good, "adam": {**adam, "exp_avg_sq": [-torch.ones_like(t) for t in adam["exp_avg_sq"]]}}
    torch.save(diverging, tmp_path / "diverging.pt")
    result = tiny_run(tmp_path / "d", "x", 64 * 3, "--resume", str(tmp_path / "diverging.pt"))
    assert result.returncode == 1, result.stderr
    assert result.stderr.strip().endswith(f"stopped, last good checkpoint: {tmp_path / 'diverging.pt'}"), result.stderr


def evaluate_model(model, *flags):
    command = [sys.executable, os.path.join(ROOT, "scripts", "evaluate.py"), str(model), "--episodes", "1", *flags]
    return subprocess.run(command, capture_output=True, text=True)


@pytest.mark.slow
def test_bad_models_and_flags_are_one_line_before_anything_is_written(tmp_path):
    """Each of these used to end in a traceback (or a C++ abort, or 'return 0.00 +- 0.00')."""
    import torch

    import ppo_procgen_bae

    one_line(tiny_run(tmp_path / "clip", "run", 64, "--clip-coef", "1e300"), "--clip-coef: must be in (0, 10]")
    assert not os.path.exists(tmp_path / "clip")
    home = {k: v for k, v in os.environ.items() if not k.startswith("WANDB_")} | {"HOME": str(tmp_path)}
    command = [sys.executable, SCRIPT, *TINY, "--total-timesteps", "64", "--run-dir", str(tmp_path / "t"), "--track"]
    tracked = subprocess.run(command, capture_output=True, text=True, env=home)
    one_line(tracked, "--track needs a W&B login", "WANDB_MODE=offline")
    assert tiny_run(tmp_path, "run", 64, "--save-model").returncode == 0
    model = torch.load(tmp_path / "run" / "model.pt", weights_only=False)
    procgen = {"args": vars(ppo_procgen_bae.parse_args([])), "agent": ppo_procgen_bae.Agent(15).state_dict()}
    nan_agent = {k: torch.full_like(v, float("nan")) if v.is_floating_point() else v for k, v in model["agent"].items()}
    cases = {
        "no_env_id": ({**model, "args": {k: v for k, v in model["args"].items() if k != "env_id"}}, "have no env_id"),
        "obs_rms": ({**model, "obs_rms": {"mean": [0.0] * 3, "var": [1.0] * 3}}, "observation mean has shape (3,)"),
        "nan": ({**model, "agent": nan_agent}, "holds non-finite weights"),
        "no_num_levels": (
            {**procgen, "args": {k: v for k, v in procgen["args"].items() if k != "num_levels"}},
            "have no num_levels",
        ),
        "unknown_game": ({**procgen, "args": {**procgen["args"], "env_id": "notagame"}}, "--env-id fails"),
        "procgen_nan": (
            {**procgen, "agent": {k: v * float("nan") for k, v in procgen["agent"].items()}},
            "holds non-finite weights",
        ),
    }
    for name, (state, message) in cases.items():
        torch.save(state, tmp_path / f"{name}.pt")
        one_line(evaluate_model(tmp_path / f"{name}.pt", "--video", str(tmp_path / "v" / "x.mp4")), message)
        assert not os.path.exists(tmp_path / "v"), name
    # A resume from nan weights is refused too.
    resumed = tiny_run(tmp_path, "run", 128, "--resume", str(tmp_path / "nan.pt"))
    one_line(resumed, "holds non-finite weights")


def test_plot_on_environments_with_no_method_in_common_is_one_line(tmp_path):
    event_file_with_returns(tmp_path / "runs" / "dm_control-cartpole-three_poles-v0__gae__1", [1.0, 2.0])
    event_file_with_returns(tmp_path / "runs" / "HalfCheetahBulletEnv-v0__bae__1", [1.0, 2.0])
    command = [sys.executable, os.path.join(ROOT, "scripts", "plot.py"), str(tmp_path / "runs")]
    result = subprocess.run([*command, "--out", str(tmp_path / "out")], capture_output=True, text=True)
    one_line(result, "the environments have no method in common", "HalfCheetahBulletEnv-v0: bae")
    assert not os.path.exists(tmp_path / "out")


def test_ctrl_c_during_the_sweeps_flag_check_is_one_line(tmp_path):
    start = subprocess.Popen(
        ["bash", SWEEP, "smoke", "--dry-run", "--run-dir", str(tmp_path)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    time.sleep(1.5)  # the check imports the training script (torch): seconds
    os.killpg(start.pid, signal.SIGINT)
    _, stderr = start.communicate(timeout=60)
    assert start.returncode != 0 and "Traceback" not in stderr and len(stderr.strip().splitlines()) <= 1, stderr
