import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator  # noqa: E402


def usage_error_lines(main, flags, monkeypatch, capsys, env_builders):
    """Run a script's main(flags) expecting exit status 2 before any env is built; its stderr lines."""
    import pytest

    def no_env(*args, **kwargs):
        raise AssertionError("an environment was built")

    for module, name in env_builders:
        monkeypatch.setattr(module, name, no_env)
    with pytest.raises(SystemExit) as exit_info:
        main(flags)
    assert exit_info.value.code == 2
    return capsys.readouterr().err.strip().splitlines()


def read_scalars(run_path):
    """{tag: [(step, value), ...]} from the TensorBoard event files under run_path."""
    acc = EventAccumulator(run_path, size_guidance={"scalars": 0})
    acc.Reload()
    return {tag: [(e.step, e.value) for e in acc.Scalars(tag)] for tag in acc.Tags()["scalars"]}
