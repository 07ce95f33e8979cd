"""scripts/sweep.sh --slurm on a real one-node Slurm: `make test-slurm` brings one up (scripts/local_slurm.sh),
runs these tests and stops it. Elsewhere they are skipped."""

import os
import re
import subprocess
import time

import pytest

from conftest import ROOT, read_scalars

LOCAL_SLURM = os.environ.get("LOCAL_SLURM_DIR", "/tmp/bae-local-slurm")
pytestmark = [
    pytest.mark.slurm,
    pytest.mark.skipif(
        os.environ.get("SLURM_CONF") != os.path.join(LOCAL_SLURM, "slurm.conf"),
        reason="needs the local cluster of scripts/local_slurm.sh (make test-slurm)",
    ),
]
CARTPOLE = "dm_control-cartpole-three_poles-v0"


def sweep(*args):
    result = subprocess.run(
        ["bash", os.path.join(ROOT, "scripts", "sweep.sh"), *args], capture_output=True, text=True, cwd=ROOT
    )
    assert result.returncode == 0, result.stdout + result.stderr
    return int(re.search(r"Submitted batch job (\d+)", result.stdout).group(1))


def queue(job):
    """{array task id: (state, reason, expected start)} of every task Slurm still holds a record of, in any
    state (-t all: nothing squeue's default filter hides, a task being requeued included); None once Slurm
    has forgotten the job (MinJobAge after its last task ended); {} while squeue fails otherwise (a busy
    controller), which never reads as "gone"."""
    out = subprocess.run(
        ["squeue", "-h", "-r", "-t", "all", "-j", str(job), "-o", "%i %T %r %S"], capture_output=True, text=True
    )
    if out.returncode != 0:
        return None if "Invalid job id" in out.stderr else {}
    return {line.split()[0]: tuple(line.split()[1:4]) for line in out.stdout.splitlines()}


def seconds_until(stamp):
    """Seconds from now to squeue's %S time (local time); 0 for N/A or an unknown time."""
    try:
        return time.mktime(time.strptime(stamp, "%Y-%m-%dT%H:%M:%S")) - time.time()
    except ValueError:
        return 0


def wait_for(job, timeout, release_after=10):
    """Wait until Slurm has forgotten the job: a requeued task keeps its record, so only the end of its last
    start lets it go. A task requeued by its own script waits out Slurm's requeue delay (about 2 minutes) as
    pending for its begin time; the tests move that begin time to release_after seconds from now. Not at
    once: a task started again within a second of its requeue can reach slurmd while its last start is
    still being cleaned up, and slurmd then refuses it ("Job credential revoked": the task ends FAILED)."""
    deadline = time.time() + timeout
    while (tasks := queue(job)) is not None:
        for task, (state, reason, start) in tasks.items():
            if state == "PENDING" and reason == "BeginTime" and seconds_until(start) > release_after + 5:
                begin = f"StartTime=now+{release_after}"
                subprocess.run(["scontrol", "update", f"JobId={task}", begin], capture_output=True)
        assert time.time() < deadline, f"job {job} still queued: {tasks}"
        time.sleep(1)


def completions():
    """What Slurm's job-completion log holds so far (a job's line each time it ends or is requeued)."""
    path = os.path.join(LOCAL_SLURM, "jobcomp.txt")
    return open(path).read() if os.path.exists(path) else ""


def test_the_smoke_sweep_runs_as_a_job_array_and_every_task_finishes(tmp_path):
    job = sweep("smoke", "--slurm", "--run-dir", str(tmp_path), "--max-running", "2", "--time", "00:05:00")
    wait_for(job, timeout=300)
    for method in ("gae", "bae", "rad", "drac"):
        name = f"{CARTPOLE}__{method}__1"
        assert (tmp_path / "logs" / f"{name}.done").exists(), (tmp_path / "logs" / f"{name}.log").read_text()
        assert any(f.startswith("events.out.tfevents") for f in os.listdir(tmp_path / name))
        assert [s for s, _ in read_scalars(str(tmp_path / name))["losses/value_loss"]] == [64, 128]
    again = sweep("smoke", "--slurm", "--run-dir", str(tmp_path))  # a finished run is never run again
    wait_for(again, timeout=120)
    slurm_logs = "".join(p.read_text() for p in (tmp_path / "logs").glob(f"slurm-{again}_*.log"))
    assert slurm_logs.count("finished already") == 4


def test_a_run_past_its_time_limit_checkpoints_before_it_requeues_resumes_and_finishes(tmp_path):
    # Tasks of two minutes, each told 30 s before its limit (Slurm sends it up to 60 s earlier), and at least
    # 2 minutes of training even at 6,000 SPS (this config runs at 1,600-4,000 SPS on the machines it ran on):
    # it cannot finish in one. The smoke preset's eager updates keep the start of every task short. The wait allows
    # for 700 SPS, a machine shared with other work.
    total = 64 * 12000
    earlier = completions()
    job = sweep(
        "smoke",
        "--slurm",
        "--run-dir",
        str(tmp_path),
        "--methods",
        "gae",
        "--total-timesteps",
        str(total),
        "--time",
        "00:02:00",
        "--signal",
        "30",
        "--",
        "--checkpoint-every",
        "0",
    )
    wait_for(job, timeout=1800)
    name = f"{CARTPOLE}__gae__1"
    log = (tmp_path / "logs" / f"{name}.log").read_text()
    assert (tmp_path / "logs" / f"{name}.done").exists(), log
    starts = re.split(r"(?m)^(?=\[sweep\.slurm \S+ job \d+, start \d+\] task 0 starts)", log)[1:]  # one part per start
    assert len(starts) >= 2 and starts[-1].rstrip().endswith("] finished"), log
    last_update = f"update {total // 64}/{total // 64} "
    for attempt, (part, after) in enumerate(zip(starts, starts[1:] + [None])):
        started = re.match(r"\[sweep\.slurm (\S+) job \d+, start (\d+)\]", part)
        warned = re.search(r"\[sweep\.slurm (\S+) job \d+, start (\d+)\] USR1: the time limit is near", part)
        assert int(started[2]) == attempt and (warned or after is None), part
        if warned is None:
            continue
        seconds = time.mktime(time.strptime(warned[1], "%Y-%m-%dT%H:%M:%S")) - time.mktime(
            time.strptime(started[1], "%Y-%m-%dT%H:%M:%S")
        )
        assert int(warned[2]) == attempt and 0 <= seconds < 120, part  # before the two-minute limit
        if last_update in part[: warned.start()]:  # the warning came as the run ended: its next start trains nothing
            assert after is None or f"after update {total // 64} " in after, part
            continue
        stopped = re.search(r"stopped after update (\d+);", part)
        assert "SIGTERM: finishing this update" in part and stopped and int(stopped[1]) > 0, part
        assert "stopped at its checkpoint before the time limit: requeued" in part, part
        assert re.search(rf"resuming \S+ after update {stopped[1]} ", after), after  # from its checkpoint
    assert [s for s, _ in read_scalars(str(tmp_path / name))["losses/value_loss"]] == list(range(64, total + 1, 64))
    ended = completions()[len(earlier) :]
    assert ended.count("JobState=") >= len(starts) and "JobState=TIMEOUT" not in ended, ended
    leftover = subprocess.run(["pgrep", "-f", str(tmp_path)], capture_output=True, text=True).stdout
    assert leftover == "", f"processes left behind: {leftover}"
