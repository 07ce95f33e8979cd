import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "scripts"))

from tensorboard_logs import read_scalars  # noqa: E402, F401  (the tests' reader of TensorBoard logs)

# What both scripts log for --method bae only (advantage.bae_diagnostics).
BAE_TAGS = [
    f"charts/bae_{name}"
    for name in ("value_gap", "advantage_distance", "advantage_correlation", "advantage_sign_flips")
]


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


def video_frames(path):
    """The number of frames an MP4 decodes to (imageio-ffmpeg), and their size (width, height)."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import imageio_ffmpeg
    frames = imageio_ffmpeg.read_frames(str(path))
    size = next(frames)["size"]
    return sum(1 for _ in frames), size


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: end-to-end training runs; `make test-fast` leaves them out")
    config.addinivalue_line("markers", "slurm: needs the local cluster of scripts/local_slurm.sh (`make test-slurm`)")
