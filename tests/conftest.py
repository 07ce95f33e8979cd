import os
import sys

# One torch thread per test process: pytest-xdist runs one worker per core, and torch's default of one thread per
# core in each worker oversubscribes them (a Procgen resume test ran 16x slower beside two busy processes).
# Set before any test module imports torch; the subprocesses the tests start inherit it.
os.environ.setdefault("OMP_NUM_THREADS", "1")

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


def same_table(regenerated, committed):
    """Two lists of csv.DictReader rows agree: text equal, numbers to 1e-9 relative. The committed tables were
    made on one CPU; float64 statistics made on another may differ in the last digits, never at 1e-9."""
    import math

    def number(text):
        try:
            return float(text)
        except ValueError:
            return None

    if len(regenerated) != len(committed):
        return False
    for new, old in zip(regenerated, committed):
        if new.keys() != old.keys():
            return False
        for key in old:
            a, b = number(new[key]), number(old[key])
            if a is None or b is None:
                if new[key] != old[key]:
                    return False
            elif not (math.isclose(a, b, rel_tol=1e-9, abs_tol=1e-12) or (math.isnan(a) and math.isnan(b))):
                return False
    return True


def video_frames(path, fps=False):
    """The number of frames an MP4 decodes to (imageio-ffmpeg), and their size (width, height); with fps, also
    its frame rate."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import imageio_ffmpeg
    frames = imageio_ffmpeg.read_frames(str(path))
    meta = next(frames)
    count = sum(1 for _ in frames)
    return (count, meta["size"], meta["fps"]) if fps else (count, meta["size"])


def pytest_configure(config):
    config.addinivalue_line("markers", "slow: end-to-end training runs; `make test-fast` leaves them out")
    config.addinivalue_line("markers", "slurm: needs the local cluster of scripts/local_slurm.sh (`make test-slurm`)")
