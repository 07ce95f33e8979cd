"""The golden test: at a fixed seed on the CPU, the scalars each method logs in its first 2 updates on a small
config of each script equal the committed record (tests/data/golden_scalars.json) within RTOL relative or ATOL
absolute. The continuous record was made by commit a0d3e4f, the code of the 2M sweep, on an Intel Xeon
(AVX-512), so every run in docs/results/2M stays comparable with new ones; the Procgen record by commit
5d9eb1f on an AMD EPYC (AVX2). A change that alters training must say so and record anew:

    python tests/test_golden.py --record [--code CHECKOUT] [--scripts continuous procgen]

The tolerance is measured (scripts/golden_spread.py, docs/BENCHMARKS.md): other CPUs and pinned CPU dispatches
(MKL's code path and reproducibility mode, oneDNN's ISA) use at most half of it, and every small real change
tried (--clip-coef 0.21; --learning-rate, --vf-coef or --drac-coef 1% higher) exceeds it, for both scripts and
all four methods. The absolute part is for values near zero, such as Procgen's explained variance early on.
"""

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "scripts"))
from tensorboard_logs import read_scalars, training_methods  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
RECORD = os.path.join(ROOT, "tests", "data", "golden_scalars.json")
METHODS = training_methods()
CONFIGS = {  # 2 updates each; Cartpole's first episode ends at step 1000
    "continuous": (
        "ppo_continuous_bae.py",
        [
            "--env-id",
            "dm_control/cartpole-three_poles-v0",
            "--seed",
            "3",
            "--total-timesteps",
            "2048",
            "--num-steps",
            "1024",
            "--num-minibatches",
            "4",
            "--update-epochs",
            "2",
        ],
    ),
    "procgen": (
        "ppo_procgen_bae.py",
        [
            "--env-id",
            "starpilot",
            "--seed",
            "3",
            "--num-envs",
            "8",
            "--num-steps",
            "32",
            "--total-timesteps",
            "512",
            "--num-minibatches",
            "2",
            "--update-epochs",
            "2",
            "--num-eval-envs",
            "4",
            "--eval-every",
            "1",
            "--eval-steps",
            "32",
            "--no-bf16",  # the record's precision, whatever the CPU's fastest
        ],
    ),
}
UNTIMED = {"charts/SPS"}  # everything else logged is a function of the seed
RTOL, ATOL = 5e-5, 2e-6


def logged_scalars(script, flags, method, code=ROOT, env=None):
    """{tag: [[step, value], ...]} of one short run of `script` from checkout `code`, with extra environment
    variables `env` (scripts/golden_spread.py pins the CPU dispatch with them)."""
    with tempfile.TemporaryDirectory() as run_dir:
        result = subprocess.run(
            [
                sys.executable,
                os.path.join(code, script),
                *flags,
                "--method",
                method,
                "--num-threads",
                "1",
                "--run-dir",
                run_dir,
                "--run-name",
                "golden",
            ],
            capture_output=True,
            text=True,
            env={**os.environ, "CUDA_VISIBLE_DEVICES": "", **(env or {})},
        )
        assert result.returncode == 0, result.stderr[-3000:]
        scalars = read_scalars(os.path.join(run_dir, "golden"))
    return {
        tag: [[step, value] for step, value in events] for tag, events in sorted(scalars.items()) if tag not in UNTIMED
    }


def differences(recorded, logged, exact=False):
    """What differs between two {tag: [[step, value], ...]}, one line each (empty when they agree); within the
    record's tolerance, or bit for bit if `exact`."""
    rtol, atol = (0.0, 0.0) if exact else (RTOL, ATOL)
    missing = sorted(recorded.keys() - logged.keys())  # a tag logged beyond the record is new, not a change
    lines = [f"tags: recorded {sorted(recorded)}, logged {sorted(logged)}; missing {missing}"] if missing else []
    for tag in sorted(recorded.keys() & logged.keys()):
        old, new = recorded[tag], logged[tag]
        if [s for s, _ in old] != [s for s, _ in new]:
            lines.append(f"{tag}: steps {[s for s, _ in old]} -> {[s for s, _ in new]}")
            continue
        lines += [
            f"{tag} at step {s}: {a!r} -> {b!r}"
            for (s, a), (_, b) in zip(old, new)
            if not math.isclose(a, b, rel_tol=rtol, abs_tol=atol)
        ]
    return lines


@pytest.mark.slow
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_logged_scalars_equal_the_golden_record(name, method):
    with open(RECORD) as f:
        recorded = json.load(f)[name][method]
    assert "losses/value_loss" in recorded and len(recorded["losses/value_loss"]) == 2
    logged = logged_scalars(*CONFIGS[name], method)
    assert not differences(recorded, logged), "\n".join(differences(recorded, logged))


def test_the_comparison_sees_a_change_past_the_tolerance():
    record = {"losses/value_loss": [[64, 0.5], [128, 0.25]], "charts/episodic_return": [[100, 3.0]]}
    assert differences(record, json.loads(json.dumps(record))) == []
    assert differences(record, {**record, "losses/value_loss": [[64, 0.5 * (1 + 4e-5)], [128, 0.25]]}) == []
    changed = differences(record, {**record, "losses/value_loss": [[64, 0.5 * (1 + 6e-5)], [128, 0.25]]})
    assert len(changed) == 1 and changed[0].startswith("losses/value_loss at step 64")
    assert differences(record, {"losses/value_loss": record["losses/value_loss"]})[0].startswith("tags:")
    assert differences(record, {**record, "charts/bae_value_gap": [[64, 0.1]]}) == []
    near_zero = {"losses/explained_variance": [[64, 1e-4]]}
    assert differences(near_zero, {"losses/explained_variance": [[64, 1e-4 + 1.5e-6]]}) == []
    assert len(differences(near_zero, {"losses/explained_variance": [[64, 1e-4 + 3e-6]]})) == 1
    assert "steps" in differences(record, {**record, "charts/episodic_return": [[101, 3.0]]})[0]
    nudged = {**record, "losses/value_loss": [[64, 0.5 * (1 + 1e-7)], [128, 0.25]]}
    assert differences(record, nudged) == [] and len(differences(record, nudged, exact=True)) == 1


def main():
    p = argparse.ArgumentParser(description="Record the golden scalars (tests/data/golden_scalars.json).")
    how = p.add_mutually_exclusive_group(required=True)
    how.add_argument("--record", action="store_true")
    how.add_argument(
        "--compare",
        nargs=2,
        metavar=("OLD", "NEW"),
        help="print where two checkouts' scalars differ on this machine, config by config and method by method",
    )
    p.add_argument("--code", default=ROOT, help="the checkout whose scripts record (default: this one)")
    p.add_argument("--scripts", nargs="+", default=sorted(CONFIGS), choices=sorted(CONFIGS))
    p.add_argument("--exact", action="store_true", help="--compare: bit for bit, not within the record's tolerance")
    args = p.parse_args()
    if args.compare:
        for name in args.scripts:
            script, flags = CONFIGS[name]
            for method in METHODS:
                old, new = (logged_scalars(script, flags, method, code) for code in args.compare)
                lines = differences(old, {tag: events for tag, events in new.items() if tag in old}, args.exact)
                print(f"{name} {method}: " + (f"{len(lines)} differences, first: {lines[0]}" if lines else "equal"))
        return
    record = {}
    if os.path.exists(RECORD):
        with open(RECORD) as f:
            record = json.load(f)
    commit = subprocess.run(
        ["git", "-C", args.code, "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    ).stdout.strip()
    for name in args.scripts:
        record[name] = {"commit": commit, **{m: logged_scalars(*CONFIGS[name], m, args.code) for m in METHODS}}
        print(f"recorded {name} at {commit}")
    tmp = RECORD + ".tmp"
    with open(tmp, "w") as f:
        json.dump(record, f, indent=1, sort_keys=True)
    os.replace(tmp, RECORD)


if __name__ == "__main__":
    main()
