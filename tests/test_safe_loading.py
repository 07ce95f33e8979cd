"""Checkpoints and models load with weights_only=True: a file that would run code on load is refused with
one error line, and every file the scripts write, now or at commit a0d3e4f, still loads."""

import os
import subprocess
import sys

import numpy as np
import pytest
import torch

import ppo_continuous_bae
import ppo_procgen_bae
from conftest import ROOT

OLD = os.path.join(ROOT, "tests", "data", "a0d3e4f")


class Payload:
    """Unpickling this runs a command: it writes a marker file."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (os.system, (f"touch {self.marker}",))


@pytest.mark.parametrize("load", [ppo_continuous_bae.load_checkpoint, ppo_procgen_bae.load_checkpoint])
@pytest.mark.parametrize("zip_format", [True, False], ids=["zip", "legacy"])
def test_a_file_carrying_a_pickled_payload_is_refused_and_runs_nothing(tmp_path, load, zip_format, recwarn):
    marker, path = tmp_path / "ran", tmp_path / "model.pt"
    torch.save({"args": {"env_id": "x"}, "agent": Payload(marker)}, path, _use_new_zipfile_serialization=zip_format)
    with pytest.raises(Exception) as error:
        load(str(path))
    assert error.type.__name__ == "CheckpointError" and "refused, loading it could run code" in str(error.value)
    assert f"{path} holds posix.system, not only tensors" in str(error.value)  # the callable torch refused
    assert not marker.exists()
    assert not [w for w in recwarn if "weights_only" in str(w.message)]  # our line says it; torch's stays off


def test_evaluate_refuses_a_payload_with_one_error_line(tmp_path):
    marker, path = tmp_path / "ran", tmp_path / "model.pt"
    torch.save({"args": {"env_id": "x"}, "agent": Payload(marker)}, path)
    result = subprocess.run(
        [sys.executable, os.path.join(ROOT, "scripts", "evaluate.py"), str(path)], capture_output=True, text=True
    )
    assert result.returncode == 2 and not marker.exists()
    assert result.stderr.strip().splitlines() == [
        f"evaluate.py: error: {path} holds posix.system, not only tensors, numpy arrays and plain containers: "
        "refused, loading it could run code"
    ]


@pytest.mark.parametrize("name", ["checkpoint_update_000002.pt", "model.pt"])
def test_files_written_by_the_sweeps_commit_still_load(name):
    saved = ppo_continuous_bae.load_checkpoint(os.path.join(OLD, name))
    assert saved["args"]["git_commit"].startswith("a0d3e4f")
    assert isinstance(saved["obs_rms"]["mean"], np.ndarray) and saved["obs_rms"]["mean"].shape == (11,)
    agent = ppo_continuous_bae.Agent(11, 1)
    agent.load_state_dict(saved["agent"])
    if name.startswith("checkpoint"):
        assert isinstance(saved["rng"]["numpy"][1], np.ndarray) and saved["iteration"] == 2
        assert float(saved["adam"]["step"]) == 2 * 2  # 2 updates of 2 minibatch steps


def test_a_truncated_file_is_still_called_truncated(tmp_path):
    path = tmp_path / "update_000001.pt"
    with open(os.path.join(OLD, "checkpoint_update_000002.pt"), "rb") as f:
        path.write_bytes(f.read()[:5000])
    with pytest.raises(ppo_continuous_bae.CheckpointError, match="truncated or corrupt"):
        ppo_continuous_bae.load_checkpoint(str(path))


def test_every_committed_model_loads_safely():
    import glob

    models = glob.glob(os.path.join(ROOT, "docs", "results", "**", "model.pt"), recursive=True)
    assert len(models) >= 2  # the paper-budget runs commit theirs
    for path in models:
        saved = ppo_continuous_bae.load_checkpoint(path)
        procgen = "distribution_mode" in saved["args"]  # a Procgen model has no observation statistics
        assert {"args", "agent"} | (set() if procgen else {"obs_rms"}) <= set(saved), path
        assert saved["args"]["save_model"], path


def bad_files(tmp_path):
    """(path, what the one-line message must say) for files that are no checkpoint, none of them code."""
    (tmp_path / "random.pt").write_bytes(np.random.default_rng(0).bytes(4096))
    torch.save({"weight": torch.zeros(2)}, tmp_path / "state_dict.pt")
    torch.save({"args": "--seed 1", "agent": {}}, tmp_path / "string_args.pt")
    return [
        (tmp_path / "random.pt", "is truncated or corrupt"),
        (tmp_path / "state_dict.pt", "is not a checkpoint or model of these scripts"),
        (tmp_path / "string_args.pt", "is not a checkpoint or model of these scripts"),
        (tmp_path / "missing.pt", "missing.pt: no such file"),
        (tmp_path, "is a folder: pass a file in it"),
    ]


@pytest.mark.parametrize("load", [ppo_continuous_bae.load_checkpoint, ppo_procgen_bae.load_checkpoint])
def test_a_file_that_is_no_checkpoint_says_what_it_is_and_is_not_called_code(tmp_path, load):
    for path, message in bad_files(tmp_path):
        with pytest.raises(Exception) as error:
            load(str(path))
        assert error.type.__name__ == "CheckpointError" and message in str(error.value), (path, error.value)
        assert "could run code" not in str(error.value)


@pytest.mark.parametrize("module", [ppo_continuous_bae, ppo_procgen_bae])
def test_resume_of_a_final_model_says_to_pass_a_checkpoint(module, monkeypatch, capsys):
    from conftest import usage_error_lines

    builders = [(module, "make_vector_env" if module is ppo_continuous_bae else "make_train_envs")]
    err = usage_error_lines(module.main, ["--resume", os.path.join(OLD, "model.pt")], monkeypatch, capsys, builders)
    assert len(err) == 1 and "is a final model (--save-model), not a checkpoint" in err[0], err


def test_evaluate_on_a_run_folder_says_it_is_a_folder(tmp_path):
    result = subprocess.run(
        [sys.executable, os.path.join(ROOT, "scripts", "evaluate.py"), str(tmp_path)], capture_output=True, text=True
    )
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        f"evaluate.py: error: {tmp_path} is a folder: pass a file in it, such as <run>/checkpoints/update_<N>.pt"
    ]
