"""ppo_continuous_bae.py: checkpoints, resume, signals, non-finite stops, evaluation."""

import copy
import errno
import glob
import os
import shutil
import signal
import subprocess
import sys
import time

import gymnasium as gym
import numpy as np
import pytest
import torch

import ppo_continuous_bae
import ppo_procgen_bae
from conftest import ROOT, read_scalars, video_frames

pytestmark = pytest.mark.slow  # every test here trains

ENV = ["--env-id", "dm_control/cartpole-three_poles-v0"]
# Eager: the compiled path is tested in test_continuous.py and test_run_safety.py.
TINY = ["--num-steps", "64", "--num-minibatches", "2", "--update-epochs", "1", "--no-compile"]


def evaluate(*args):
    """scripts/evaluate.py with args, its output captured."""
    script = os.path.join(ROOT, "scripts", "evaluate.py")
    return subprocess.run([sys.executable, script, *map(str, args)], capture_output=True, text=True, timeout=600)


def command(run_dir, total, *flags):
    return [
        sys.executable,
        os.path.join(ROOT, "ppo_continuous_bae.py"),
        *ENV,
        *TINY,
        "--total-timesteps",
        str(total),
        "--run-dir",
        str(run_dir),
        "--run-name",
        "run",
        "--checkpoint-every",
        "1",
        *flags,
    ]


def checkpoints(run_dir):
    return sorted(glob.glob(os.path.join(run_dir, "run", "checkpoints", "update_*.pt")))


def start_and_wait_for_checkpoint(cmd, run_dir, update):
    """Start cmd and return once it has written the checkpoint of update `update` or a later one
    (only the two newest are kept, so a fast run may have removed that one already)."""
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.time() + 120
    while not any(int(os.path.basename(p)[7:13]) >= update for p in checkpoints(run_dir)):
        assert proc.poll() is None, proc.communicate()
        assert time.time() < deadline
        time.sleep(0.05)
    return proc


def logged_steps(run_dir, tag="losses/value_loss"):
    return [step for step, _ in read_scalars(os.path.join(run_dir, "run"))[tag]]


def test_sigkill_mid_run_then_resume_logs_every_update_once(tmp_path):
    total = 64 * 100  # room to be killed mid-run: SIGKILL comes within 50 ms of update 4's checkpoint
    proc = start_and_wait_for_checkpoint(command(tmp_path, total), tmp_path, 4)
    proc.kill()
    proc.communicate()
    assert proc.returncode == -signal.SIGKILL
    resumed = subprocess.run(command(tmp_path, total, "--resume", "auto"), capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr
    assert "resuming" in resumed.stdout and "fresh episodes" in resumed.stdout
    assert logged_steps(tmp_path) == list(range(64, total + 1, 64))
    assert logged_steps(tmp_path, "charts/SPS") == list(range(64, total + 1, 64))
    assert [os.path.basename(p) for p in checkpoints(tmp_path)] == ["update_000099.pt", "update_000100.pt"]


def test_sigterm_checkpoints_and_exits_then_resume_finishes(tmp_path):
    total = 64 * 400
    proc = start_and_wait_for_checkpoint(command(tmp_path, total), tmp_path, 2)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "SIGTERM: finishing this update" in err and "stopped after update" in out
    stopped_at = int(out.split("stopped after update ")[1].split(";")[0])
    assert stopped_at < 400 and checkpoints(tmp_path)[-1].endswith(f"update_{stopped_at:06d}.pt")
    assert logged_steps(tmp_path)[-1] == 64 * stopped_at
    checkpoint = ppo_continuous_bae.load_checkpoint(checkpoints(tmp_path)[-1])
    assert checkpoint["global_step"] == 64 * stopped_at and checkpoint["iteration"] == stopped_at


@pytest.mark.parametrize(
    "script, factory, flags",
    [
        ("ppo_continuous_bae", "make_vector_env", [*ENV, *TINY]),
        ("ppo_procgen_bae", "make_train_envs", ["--env-id", "starpilot", "--num-envs", "2", "--num-steps", "16"]),
    ],
)
def test_a_sigterm_while_the_environments_are_built_ends_the_run_at_the_first_checkpoint(
    script, factory, flags, tmp_path
):
    # Slurm's warning can come before a slow start-up is over (seen in CI): the run must not die uncheckpointed.
    code = (
        "import os, signal, sys\n"
        f"import {script} as script\n"
        f"build = script.{factory}\n"
        f"script.{factory} = lambda *a, **k: os.kill(os.getpid(), signal.SIGTERM) or build(*a, **k)\n"
        "script.main(sys.argv[1:])\n"
    )
    run = [*flags, "--total-timesteps", "100000", "--run-dir", str(tmp_path), "--run-name", "run"]
    done = subprocess.run([sys.executable, "-c", code, *run], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert done.returncode == 128 + signal.SIGTERM, done.stderr
    assert "SIGTERM: finishing this update" in done.stderr and "stopped after update 1;" in done.stdout
    assert [os.path.basename(p) for p in checkpoints(tmp_path)] == ["update_000001.pt"]


@pytest.mark.parametrize(
    "script, flags",
    [
        ("ppo_continuous_bae", [*ENV, *TINY, "--total-timesteps", "128"]),
        (
            "ppo_procgen_bae",
            ["--env-id", "starpilot", "--num-envs", "2", "--num-steps", "16", "--total-timesteps", "64"],
        ),
    ],
)
def test_a_sigterm_in_the_last_update_leaves_a_complete_run_with_its_model_and_exit_status_0(script, flags, tmp_path):
    # Slurm's warning can land as a run ends (seen in CI): a run that did all its updates is finished, not stopped.
    code = (
        "import os, signal, sys\n"
        f"import {script} as script\n"
        "write = script.write_checkpoint\n"
        "def signalled(folder, iteration, *rest):\n"
        "    if iteration == 2:\n"
        "        os.kill(os.getpid(), signal.SIGTERM)\n"
        "    return write(folder, iteration, *rest)\n"
        "script.write_checkpoint = signalled\n"
        "script.main(sys.argv[1:])\n"
    )
    run = [*flags, "--checkpoint-every", "1", "--save-model", "--run-dir", str(tmp_path), "--run-name", "run"]
    done = subprocess.run([sys.executable, "-c", code, *run], capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "SIGTERM: finishing this update" in done.stderr and "stopped after" not in done.stdout
    assert "SIGTERM came as the run ended: it ran all its updates" in done.stdout
    assert (tmp_path / "run" / "model.pt").exists()
    assert [os.path.basename(p) for p in checkpoints(tmp_path)] == ["update_000001.pt", "update_000002.pt"]


def assert_same(a, b, where="state"):
    """a == b, recursively through dicts, lists and tuples of tensors, arrays and plain values."""
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for key in a:
            assert_same(a[key], b[key], f"{where}[{key!r}]")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b)):
            assert_same(x, y, f"{where}[{i}]")
    elif isinstance(a, torch.Tensor):
        assert torch.equal(a.cpu(), b.cpu()), where
    elif isinstance(a, np.ndarray):
        assert np.array_equal(a, b), where
    else:
        assert a == b, where


class Killed(Exception):
    """Stands in for a SIGKILL right after a checkpoint."""


def run_killed_after_checkpoint(module, monkeypatch, argv, iteration):
    """module.main(argv), killed right after it writes the checkpoint of update `iteration`."""
    write_checkpoint = module.write_checkpoint

    def write_then_die(checkpoint_dir, at, state, writer):
        path = write_checkpoint(checkpoint_dir, at, state, writer)
        if at == iteration:
            raise Killed
        return path

    monkeypatch.setattr(module, "write_checkpoint", write_then_die)
    with pytest.raises(Killed):
        module.main(argv)
    monkeypatch.setattr(module, "write_checkpoint", write_checkpoint)


def capture_resumed_states(module, monkeypatch):
    """{run_dir: the state (checkpoint_state, less args) each later resume of module.main restored}."""
    restore, resumed = module.restore_state, {}

    def restore_and_capture(checkpoint, stateful, generators, run_path, args):
        progress = restore(checkpoint, stateful, generators, run_path, args)
        state = module.checkpoint_state(args, checkpoint["iteration"], checkpoint["global_step"], stateful, generators)
        resumed[checkpoint["args"]["run_dir"]] = {k: copy.deepcopy(v) for k, v in state.items() if k != "args"}
        return progress

    monkeypatch.setattr(module, "restore_state", restore_and_capture)
    return resumed


@pytest.mark.parametrize(
    "module,flags",
    [
        (ppo_continuous_bae, [*ENV, *TINY]),
        (
            ppo_procgen_bae,
            [
                "--env-id",
                "starpilot",
                "--num-envs",
                "4",
                "--num-steps",
                "32",
                "--num-minibatches",
                "2",
                "--update-epochs",
                "1",
                "--num-eval-envs",
                "2",
                "--eval-steps",
                "8",
                "--anneal-lr",
            ],
        ),
    ],
)
def test_a_run_resumed_mid_way_continues_from_what_the_checkpoint_and_the_uninterrupted_run_hold(
    tmp_path, monkeypatch, module, flags
):
    """Killed after the checkpoint of update 2 of 4 and resumed: the state the resumed run continues from
    (parameters, every optimiser moment and step count, the normalisation statistics, every RNG state, the
    recent returns) is the checkpoint's and the uninterrupted run's at update 2, and the learning rate and the
    steps of updates 3 and 4 are the uninterrupted run's. The continuous script's episodes start afresh."""
    batch = 64 if module is ppo_continuous_bae else 128
    common = [*flags, "--total-timesteps", str(4 * batch), "--checkpoint-every", "2", "--seed", "4"]
    module.main([*common, "--run-dir", str(tmp_path / "whole"), "--run-name", "run"])
    run_killed_after_checkpoint(
        module, monkeypatch, [*common, "--run-dir", str(tmp_path / "killed"), "--run-name", "run"], 2
    )
    resumed = capture_resumed_states(module, monkeypatch)
    module.main([*common, "--run-dir", str(tmp_path / "killed"), "--run-name", "run", "--resume", "auto"])

    checkpoint = module.load_checkpoint(str(tmp_path / "killed" / "run" / "checkpoints" / "update_000002.pt"))
    whole = module.load_checkpoint(str(tmp_path / "whole" / "run" / "checkpoints" / "update_000002.pt"))
    state = resumed[str(tmp_path / "killed")]  # as restored, before the run goes on
    assert state["iteration"] == 2 and state["global_step"] == 2 * batch
    saved = ("args", "episodes")  # Procgen's episodes in progress: the test of a resumed Procgen run's logs below
    assert_same(state, {k: v for k, v in checkpoint.items() if k not in saved})
    assert_same(state, {k: v for k, v in whole.items() if k not in saved})
    logged = {name: read_scalars(str(tmp_path / name / "run")) for name in ("whole", "killed")}
    for tag in ("charts/learning_rate", "losses/value_loss"):
        assert (
            [s for s, _ in logged["killed"][tag]]
            == [s for s, _ in logged["whole"][tag]]
            == [u * batch for u in range(1, 5)]
        )
    assert logged["killed"]["charts/learning_rate"] == logged["whole"]["charts/learning_rate"]
    assert logged["killed"]["losses/value_loss"][:2] == logged["whole"]["losses/value_loss"][:2]


PROCGEN_TINY = ["--env-id", "starpilot", "--num-envs", "4", "--num-steps", "32", "--num-minibatches", "2"]
PROCGEN_TINY += ["--update-epochs", "1", "--num-eval-envs", "2", "--eval-steps", "8", "--eval-every", "3"]


@pytest.mark.parametrize(
    "module,flags",
    [(ppo_continuous_bae, [*ENV, *TINY, "--no-anneal-lr"]), (ppo_procgen_bae, PROCGEN_TINY)],
)
def test_a_finished_run_continued_to_a_larger_budget_is_the_run_started_with_it(tmp_path, monkeypatch, module, flags):
    """A run to 2 updates, resumed with --total-timesteps of 4, continues from the state a 4-update run holds
    at update 2 (killed there and resumed, so that both start fresh episodes alike) and logs the same scalars
    for updates 3 and 4. Procgen's extra test-level evaluation after a run's last update (2 is no multiple of
    --eval-every 3) draws nothing from the training's generators."""
    batch = 64 if module is ppo_continuous_bae else 128
    common = [*flags, "--checkpoint-every", "2", "--seed", "5", "--run-name", "run"]
    module.main([*common, "--total-timesteps", str(2 * batch), "--run-dir", str(tmp_path / "short")])
    run_killed_after_checkpoint(
        module, monkeypatch, [*common, "--total-timesteps", str(4 * batch), "--run-dir", str(tmp_path / "long")], 2
    )
    resumed = capture_resumed_states(module, monkeypatch)
    for name in ("short", "long"):
        module.main(
            [*common, "--total-timesteps", str(4 * batch), "--run-dir", str(tmp_path / name), "--resume", "auto"]
        )
    short, long = resumed[str(tmp_path / "short")], resumed[str(tmp_path / "long")]
    assert short["iteration"] == 2
    assert_same(short, long)
    logged = {name: read_scalars(str(tmp_path / name / "run")) for name in ("short", "long")}
    assert logged["short"].keys() == logged["long"].keys()
    for tag in sorted(logged["short"].keys() - {"charts/SPS"}):
        assert logged["short"][tag] == logged["long"][tag], tag
    assert [s for s, _ in logged["short"]["losses/value_loss"]] == [u * batch for u in range(1, 5)]


PROCGEN_EPISODES = [*PROCGEN_TINY[:-6], "--num-eval-envs", "4", "--eval-steps", "128", "--eval-every", "2"]
PROCGEN_EPISODES += ["--seed", "6", "--no-bf16"]


@pytest.mark.parametrize("method", ["gae", "bae"])
def test_a_procgen_run_stopped_and_resumed_logs_what_the_unbroken_run_logs(tmp_path, monkeypatch, method):
    """Procgen's games, the wrappers' episode returns and lengths, the reward normaliser's discounted returns and
    the last done flags are in the checkpoint: a run killed after update 2 of 4 and resumed, and a run to 2
    updates continued to 4, log every scalar of the unbroken 4-update run but SPS, test levels included. A run
    to 3 continued to 4 also does, but for the test episodes of its extra evaluation after update 3 (3 is no
    multiple of --eval-every 2): the checkpoint holds the test games from before it."""
    common, batch = [*PROCGEN_EPISODES, "--method", method, "--run-name", "run", "--checkpoint-every", "1"], 128

    def run(name, updates, *flags):
        ppo_procgen_bae.main(
            [*common, "--run-dir", str(tmp_path / name), "--total-timesteps", str(updates * batch), *flags]
        )

    run("whole", 4)
    run_killed_after_checkpoint(
        ppo_procgen_bae, monkeypatch, [*common, "--run-dir", str(tmp_path / "killed"), "--total-timesteps", "512"], 2
    )
    run("killed", 4, "--resume", "auto")
    for updates in (2, 3):
        run(f"short{updates}", updates)
        run(f"short{updates}", 4, "--resume", "auto")
    logged = {name: read_scalars(str(tmp_path / name / "run")) for name in ("whole", "killed", "short2", "short3")}
    whole = {tag: events for tag, events in logged["whole"].items() if tag != "charts/SPS"}
    for tag in ("charts/episodic_return", "charts/test_episodic_return"):  # episodes ended after the resume
        assert [step for step, _ in whole[tag] if step > 2 * batch], tag
    assert whole["charts/bf16"] == [(u * batch, 0.0) for u in range(1, 5)]
    assert {tag: logged["killed"][tag] for tag in whole} == whole
    assert {tag: logged["short2"][tag] for tag in whole} == whole
    extra = {
        tag: [e for e in logged["short3"][tag] if not (tag.startswith("charts/test_") and e[0] == 3 * batch)]
        for tag in whole
    }
    assert extra == whole


def test_a_larger_budget_with_anneal_lr_or_a_smaller_one_is_refused(tmp_path):
    cases = (
        ([], 64 * 3, f"--total-timesteps {64 * 3} (checkpoint: {64 * 2}; --anneal-lr makes the schedule depend on it)"),
        (["--no-anneal-lr"], 64, "the checkpoint is after update 2, past --total-timesteps 64 (1 updates)"),
    )
    for i, (flags, total, message) in enumerate(cases):
        subprocess.run(command(tmp_path / str(i), 64 * 2, *flags), check=True, capture_output=True)
        resume = ["--resume", checkpoints(tmp_path / str(i))[-1]]
        refused = subprocess.run(command(tmp_path / str(i), total, *flags, *resume), capture_output=True, text=True)
        assert refused.returncode == 2 and len(refused.stderr.strip().splitlines()) == 1, refused.stderr
        assert message in refused.stderr, refused.stderr


def test_corrupt_newest_checkpoint_falls_back_and_named_path_is_refused(tmp_path):
    subprocess.run(command(tmp_path, 64 * 3), check=True, capture_output=True)
    newest, previous = checkpoints(tmp_path)[-1], checkpoints(tmp_path)[-2]
    with open(newest, "r+b") as f:
        f.truncate(100)
    refused = subprocess.run(command(tmp_path, 64 * 3, "--resume", newest), capture_output=True, text=True)
    assert refused.returncode == 2
    assert refused.stderr.strip().splitlines() == [
        f"ppo_continuous_bae.py: error: checkpoint {newest} is truncated or corrupt (RuntimeError) (see --help)"
    ]
    resumed = subprocess.run(
        command(tmp_path, 64 * 4, "--resume", "auto", "--total-timesteps", str(64 * 3)), capture_output=True, text=True
    )
    assert resumed.returncode == 0, resumed.stderr
    assert f"checkpoint {newest} is truncated or corrupt" in resumed.stderr
    assert "after update 2 " in resumed.stdout and os.path.basename(previous) == "update_000002.pt"


def test_conflicting_arguments_are_refused(tmp_path):
    subprocess.run(command(tmp_path, 64 * 2), check=True, capture_output=True)
    refused = subprocess.run(
        command(tmp_path, 64 * 2, "--resume", checkpoints(tmp_path)[-1], "--method", "rad"),
        capture_output=True,
        text=True,
    )
    assert refused.returncode == 2
    assert "arguments conflict with checkpoint" in refused.stderr and "--method rad (checkpoint: bae)" in refused.stderr
    # 'auto' with other arguments finds nothing to resume and starts a new run.
    fresh = subprocess.run(
        command(tmp_path, 64 * 2, "--resume", "auto", "--seed", "9", "--run-name", "other"),
        capture_output=True,
        text=True,
    )
    assert fresh.returncode == 0 and "resuming" not in fresh.stdout


class NaNReward(gym.Env):
    observation_space = gym.spaces.Box(-1, 1, (3,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (1,), np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        return np.zeros(3, np.float32), {}

    def step(self, action):
        self.t += 1
        return np.zeros(3, np.float32), float("nan") if self.t == 100 else 1.0, False, self.t == 150, {}


def test_non_finite_loss_stops_naming_the_update_and_term(tmp_path):
    gym.register("tests/NaNReward-v0", entry_point=NaNReward)
    with pytest.raises(SystemExit) as stop:
        ppo_continuous_bae.main(
            [
                "--env-id",
                "tests/NaNReward-v0",
                *TINY,
                "--total-timesteps",
                "640",
                "--run-dir",
                str(tmp_path),
                "--run-name",
                "run",
                "--checkpoint-every",
                "1",
            ]
        )
    message = str(stop.value.code)
    assert "non-finite" in message and "value_loss" in message and "at update 2" in message
    assert message.endswith("update_000001.pt")


def greedy_returns(model_path, episodes):
    """Raw returns of the saved policy's mean action on episodes seeded 0, 1, ..., computed here
    independently of scripts/evaluate.py (with the script's one normalisation)."""
    saved = ppo_continuous_bae.load_checkpoint(model_path)
    ppo_continuous_bae.register_envs()
    env = ppo_continuous_bae.make_env(saved["args"]["env_id"])()
    agent = ppo_continuous_bae.Agent(env.observation_space.shape[0], env.action_space.shape[0])
    agent.load_state_dict(saved["agent"])
    mean, var = saved["obs_rms"]["mean"], saved["obs_rms"]["var"]
    returns = []
    for seed in range(episodes):
        obs, _ = env.reset(seed=seed)
        total, done = 0.0, False
        while not done:
            with torch.no_grad():
                action = agent.actor_mean(torch.as_tensor(ppo_continuous_bae.normalize(obs, mean, var)))
            obs, reward, terminated, truncated, _ = env.step(np.clip(action.numpy(), -1, 1))
            total, done = total + reward, terminated or truncated
        returns.append(total)
    return returns


def test_evaluate_script_reports_mean_and_std(tmp_path):
    subprocess.run(command(tmp_path, 64 * 2, "--save-model"), check=True, capture_output=True)
    result = evaluate(os.path.join(tmp_path, "run", "model.pt"), "--episodes", "2")
    assert result.returncode == 0, result.stderr
    line = result.stdout.strip().splitlines()[-1]
    assert line.startswith("dm_control/cartpole-three_poles-v0: return ") and "over 2 episodes" in line
    mean = float(line.split("return ")[1].split(" +-")[0])
    assert mean == pytest.approx(np.mean(greedy_returns(os.path.join(tmp_path, "run", "model.pt"), 2)), abs=0.01)
    # --uniform-random ignores the weights, but a model with NaN weights is refused on load all the same.
    saved = ppo_procgen_bae.load_checkpoint(os.path.join(tmp_path, "run", "model.pt"))
    saved["agent"] = {k: torch.full_like(v, float("nan")) for k, v in saved["agent"].items()}
    torch.save(saved, tmp_path / "nan.pt")
    uniform = [
        evaluate(path, "--episodes", "2", "--uniform-random")
        for path in (os.path.join(tmp_path, "run", "model.pt"), tmp_path / "nan.pt")
    ]
    assert uniform[0].returncode == 0, uniform[0].stderr
    assert "(uniformly random actions)" in uniform[0].stdout and "nan" not in uniform[0].stdout
    assert uniform[1].returncode == 2 and "holds non-finite weights" in uniform[1].stderr
    bad = evaluate(tmp_path / "nope.pt")
    assert bad.returncode == 2 and "nope.pt" in bad.stderr


def test_procgen_sigterm_resume_save_model_and_evaluate(tmp_path):
    """The Procgen script's checkpoints: SIGTERM, resume to the end, then the evaluation script."""
    steps_per_update, total = 4 * 16, 4 * 16 * 8
    cmd = [
        sys.executable,
        os.path.join(ROOT, "ppo_procgen_bae.py"),
        "--env-id",
        "starpilot",
        "--method",
        "bae",
        "--num-envs",
        "4",
        "--num-steps",
        "16",
        "--num-minibatches",
        "2",
        "--update-epochs",
        "1",
        "--num-eval-envs",
        "2",
        "--eval-every",
        "50",
        "--eval-steps",
        "8",
        "--total-timesteps",
        str(total),
        "--run-dir",
        str(tmp_path),
        "--run-name",
        "run",
        "--checkpoint-every",
        "1",
    ]
    proc = start_and_wait_for_checkpoint(cmd, tmp_path, 2)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM, err
    stopped_at = int(out.split("stopped after update ")[1].split(";")[0])
    # A different --total-timesteps under --anneal-lr conflicts with the checkpoint: refused, nothing run.
    longer = [str(2 * total) if arg == str(total) else arg for arg in cmd]
    refused = subprocess.run(
        [*longer, "--anneal-lr", "--resume", checkpoints(tmp_path)[-1]], capture_output=True, text=True
    )
    assert (
        refused.returncode == 2 and f"--total-timesteps {2 * total} (checkpoint: {total}; --anneal-lr" in refused.stderr
    )
    resumed = subprocess.run(
        [*cmd, "--resume", "auto", "--save-model", "--checkpoint-every", "0"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert resumed.returncode == 0, resumed.stderr
    assert f"after update {stopped_at} " in resumed.stdout
    assert logged_steps(tmp_path) == list(range(steps_per_update, total + 1, steps_per_update))
    model = os.path.join(tmp_path, "run", "model.pt")
    result = evaluate(model, "--episodes", "2", "--no-greedy", "--video", tmp_path / "eval" / "episode.mp4")
    assert result.returncode == 0, result.stderr
    video, *lines = result.stdout.strip().splitlines()
    assert video.startswith(f"video: {tmp_path / 'eval' / 'episode.mp4'} (")
    assert lines[0].startswith("starpilot train levels: return ") and lines[1].startswith("starpilot all levels: ")
    assert all("over 2 episodes (sampled actions)" in line for line in lines)
    frames, size = video_frames(tmp_path / "eval" / "episode.mp4")
    assert frames >= 2 and size == (512, 512)
    uniform = evaluate(model, "--episodes", "2", "--uniform-random")
    assert uniform.returncode == 0, uniform.stderr
    assert uniform.stdout.count("over 2 episodes (uniformly random actions)") == 2


def folder_digest(folder):
    """{relative path: bytes} of every file under folder."""
    return {
        os.path.relpath(os.path.join(root, name), folder): open(os.path.join(root, name), "rb").read()
        for root, _, names in os.walk(folder)
        for name in names
    }


def test_a_copied_or_renamed_run_resumes_into_its_own_folder_and_leaves_the_original_untouched(tmp_path):
    flags = ["--no-anneal-lr"]
    subprocess.run(command(tmp_path, 64 * 2, *flags), check=True, capture_output=True)
    original = tmp_path / "run"
    before = folder_digest(original)
    ways = {  # copies of the original beside it, resumed (the renamed one alone under its --run-dir, for 'auto')
        "copy": ["--resume", "auto", "--run-name", "copy"],  # --resume auto in the folder named
        "path": ["--resume", "checkpoints/update_000002.pt"],  # a checkpoint path, no --run-name: its own folder
        "renamed": ["--resume", "auto"],  # --resume auto, no --run-name: the folder the checkpoint is in
    }
    for name, resume in ways.items():
        run_dir = tmp_path / "alone" if name == "renamed" else tmp_path
        shutil.copytree(original, run_dir / name)
        if name == "path":
            resume = ["--resume", str(run_dir / name / resume[1])]
        cmd = command(run_dir, 64 * 4, *flags)
        cmd = [arg for i, arg in enumerate(cmd) if "--run-name" not in cmd[max(i - 1, 0) : i + 1]] + resume
        resumed = subprocess.run(cmd, capture_output=True, text=True)
        assert resumed.returncode == 0, resumed.stderr
        assert f"resuming {run_dir / name} after update 2" in resumed.stdout, resumed.stdout
        assert [s for s, _ in read_scalars(str(run_dir / name))["losses/value_loss"]] == [64, 128, 192, 256]
        assert folder_digest(original) == before, name


@pytest.mark.parametrize("module,flags", [(ppo_continuous_bae, [*ENV, *TINY]), (ppo_procgen_bae, PROCGEN_TINY)])
def test_a_full_disk_mid_checkpoint_is_one_line_and_leaves_the_last_good_checkpoint(
    tmp_path, monkeypatch, module, flags
):
    """The disk fills while update 3's checkpoint is written (simulated: the write stores part, then ENOSPC, as
    on a 1 MB tmpfs): one line naming the file and the last good checkpoint, no .tmp left, update 2 loads."""
    real_open = open

    class FullDisk:
        def __init__(self, path, mode):
            self.file = real_open(path, mode)

        def write(self, data):
            self.file.write(bytes(data)[:1000])
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.file.close()

    def open_filling_at_update_3(path, mode="r", *args, **kwargs):
        if str(path).endswith("update_000003.pt.tmp"):
            return FullDisk(path, mode)
        return real_open(path, mode, *args, **kwargs)

    monkeypatch.setattr(module, "open", open_filling_at_update_3, raising=False)
    batch = 64 if module is ppo_continuous_bae else 128
    run = [
        "--total-timesteps",
        str(4 * batch),
        "--checkpoint-every",
        "1",
        "--run-dir",
        str(tmp_path),
        "--run-name",
        "r",
    ]
    with pytest.raises(SystemExit) as stop:
        module.main([*flags, *run])
    folder = tmp_path / "r" / "checkpoints"
    assert str(stop.value.code).splitlines() == [
        f"{module.PROG}: error: could not write {folder / 'update_000003.pt'}: No space left on device; "
        f"the last good checkpoint is {folder / 'update_000002.pt'}"
    ]
    assert sorted(os.listdir(folder)) == ["update_000001.pt", "update_000002.pt"]
    assert module.load_checkpoint(str(folder / "update_000002.pt"))["iteration"] == 2
