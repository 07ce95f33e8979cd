"""Bad input refused before anything is built. Every numeric flag of both scripts and of scripts/evaluate.py
declares its valid interval, and each bad value (out of the interval, at an open end, nan, the infinities, not
a number, a fraction for an integer) gives one error line and exit status 2 before any environment is built or
any file is read; so does a run folder that cannot be written (or a full disk)."""

import errno
import math

import evaluate
import pytest

import augmentations
import ppo_continuous_bae
import ppo_procgen_bae
from conftest import usage_error_lines

SCRIPTS = {
    "continuous": (ppo_continuous_bae, [(ppo_continuous_bae, "make_vector_env")], []),
    "procgen": (ppo_procgen_bae, [(ppo_procgen_bae, "make_train_envs"), (ppo_procgen_bae, "make_test_envs")], []),
    "evaluate": (evaluate, [(ppo_continuous_bae, "load_checkpoint")], ["model.pt"]),
}


def numeric_flags(parser):
    """(flag, Number) of every option typed by a Number (either script's); fails on a plain int or float option."""
    plain = [a.option_strings[0] for a in parser._actions if a.type in (int, float)]
    assert not plain, f"numeric flags without a declared interval: {plain}"
    return [(a.option_strings[0], a.type) for a in parser._actions if hasattr(a.type, "interval")]


def bad_values(number):
    values = ["nan", "inf", "-inf", "one"]
    if number.kind is int:
        values.append("1.5")
    step = 1 if number.kind is int else 1e-3
    values.append(repr(number.kind(number.low) if number.interval[0] == "(" else number.kind(number.low - step)))
    if math.isfinite(number.high):
        values.append(repr(number.kind(number.high) if number.interval[-1] == ")" else number.kind(number.high + step)))
    return values


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_every_numeric_flag_refuses_its_bad_values_in_one_line(name, monkeypatch, capsys):
    module, builders, positional = SCRIPTS[name]
    flags = numeric_flags(module.build_parser())
    assert len(flags) >= (2 if name == "evaluate" else 20)
    for flag, number in flags:
        for value in bad_values(number):
            err = usage_error_lines(module.main, [*positional, flag, value], monkeypatch, capsys, builders)
            assert len(err) == 1 and f"argument {flag}:" in err[0], (flag, value, err)


@pytest.mark.parametrize("name", sorted(SCRIPTS))
def test_every_numeric_default_and_end_inside_the_interval_is_accepted(name):
    module, _, positional = SCRIPTS[name]
    parser = module.build_parser()
    for flag, number in numeric_flags(parser):
        default = parser.get_default(flag.lstrip("-").replace("-", "_"))
        inside = [default] if default is not None else []
        inside += [number.low] if number.interval[0] == "[" else []
        inside += [number.high] if number.interval[-1] == "]" else []
        for value in inside:
            assert number(repr(number.kind(value))) == value, (flag, value)


def test_the_continuous_seed_interval_ends_where_numpy_stops_taking_seeds():
    import numpy as np

    end = int(ppo_continuous_bae.Number(int, ppo_continuous_bae.SEED_RANGE).high)
    np.random.seed(end - 1)
    with pytest.raises(ValueError):
        np.random.seed(end)


@pytest.mark.parametrize("name", ["continuous", "procgen"])
def test_a_run_folder_that_cannot_be_written_is_one_line_before_any_env(name, tmp_path, monkeypatch, capsys):
    module, builders, _ = SCRIPTS[name]
    a_file = tmp_path / "a_file"
    a_file.touch()
    err = usage_error_lines(module.main, ["--run-dir", str(a_file)], monkeypatch, capsys, builders)
    assert len(err) == 1 and f"cannot write the run folder {a_file}/" in err[0] and "Not a directory" in err[0]

    # Simulated: a folder this user may not write (root may write anywhere), and a disk already full.
    for error in (PermissionError(errno.EACCES, "Permission denied"), OSError(errno.ENOSPC, "No space left on device")):

        def refuse(*args, error=error, **kwargs):
            raise error

        monkeypatch.setattr(module.tempfile, "TemporaryFile", refuse)
        err = usage_error_lines(module.main, ["--run-dir", str(tmp_path / "runs")], monkeypatch, capsys, builders)
        assert len(err) == 1 and "cannot write the run folder" in err[0] and error.strerror in err[0], err


@pytest.mark.parametrize("module", [ppo_continuous_bae, ppo_procgen_bae], ids=["continuous", "procgen"])
def test_every_augmentation_parameter_is_a_flag_with_the_augmentations_own_default(module):
    """augmentations.py is the one source of the parameters and their defaults (a method's own aside): the
    parameters --aug takes are filled in, every other --aug-* stays unset."""
    kind = module.AUG_KIND
    every = {param for name in augmentations.names(kind) for param in augmentations.parameters(name)}
    flags = {a.dest for a in module.build_parser()._actions}
    assert {f"aug_{param}" for param in every} <= flags
    for method in (m for m in module.METHODS if m != "gae"):  # gae uses no augmentation: --aug is refused there
        for name in augmentations.names(kind):
            args = module.parse_args(["--method", method, "--aug", name])
            own = module.METHOD_AUG_DEFAULTS.get(method, {})
            for param in every:
                taken = augmentations.defaults(name)
                expected = own.get(param, taken[param]) if param in taken else None
                assert getattr(args, f"aug_{param}") == expected, (method, name, param)
