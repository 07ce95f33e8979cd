"""ppo_continuous_bae.py end to end at tiny sizes."""

import math
import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import ppo_continuous_bae
from conftest import ROOT, read_scalars, usage_error_lines

TINY = ["--num-steps", "64", "--num-minibatches", "2", "--update-epochs", "2", "--total-timesteps", "128"]
ENVS = ["dm_control/cartpole-three_poles-v0", "HalfCheetahBulletEnv-v0", "MinitaurBulletEnv-v0"]
LOSSES = ["losses/value_loss", "losses/policy_loss", "losses/entropy", "losses/approx_kl",
          "losses/clipfrac", "charts/SPS", "charts/learning_rate"]


def train(tmp_path, *flags):
    name = "run"
    ppo_continuous_bae.main([*TINY, "--run-dir", str(tmp_path), "--run-name", name, *flags])
    return read_scalars(os.path.join(tmp_path, name))


@pytest.mark.parametrize("env_id", ENVS)
@pytest.mark.parametrize("method", ppo_continuous_bae.METHODS)
def test_every_method_trains_and_logs_finite_scalars(tmp_path, env_id, method):
    scalars = train(tmp_path, "--env-id", env_id, "--method", method)
    for tag in LOSSES + (["charts/bae_value_gap"] if method == "bae" else []) + (
            ["losses/drac_policy_reg", "losses/drac_value_reg"] if method == "drac" else []):
        assert [step for step, _ in scalars[tag]] == [64, 128], tag
        assert all(math.isfinite(v) for _, v in scalars[tag]), tag
    if method == "bae":
        assert all(v > 0 for _, v in scalars["charts/bae_value_gap"])


class ShortEpisodes(gym.Env):
    """Episodes of 3 to 9 steps with random rewards; remembers every raw reward it gave."""

    observation_space = gym.spaces.Box(-1, 1, (3,), np.float32)
    action_space = gym.spaces.Box(-1, 1, (2,), np.float32)
    finished = []

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.length, self.rewards = int(self.np_random.integers(3, 10)), []
        return self.observation_space.sample(), {}

    def step(self, action):
        self.rewards.append(float(self.np_random.normal() * 5))
        done = len(self.rewards) == self.length
        if done:
            ShortEpisodes.finished.append(list(self.rewards))
        return self.observation_space.sample(), self.rewards[-1], done, False, {}


def test_logged_episodic_return_is_the_sum_of_raw_rewards(tmp_path):
    gym.register("tests/ShortEpisodes-v0", entry_point=ShortEpisodes)
    ShortEpisodes.finished = []
    scalars = train(tmp_path, "--env-id", "tests/ShortEpisodes-v0", "--num-envs", "2", "--method", "gae")
    returns = [v for _, v in scalars["charts/episodic_return"]]
    lengths = [v for _, v in scalars["charts/episodic_length"]]
    assert len(returns) == len(ShortEpisodes.finished) > 20
    expected = sorted(sum(r) for r in ShortEpisodes.finished)
    np.testing.assert_allclose(sorted(returns), expected, rtol=1e-5, atol=1e-4)
    assert sorted(lengths) == sorted(len(r) for r in ShortEpisodes.finished)


def test_same_seed_gives_identical_first_update(tmp_path):
    flags = ["--env-id", "dm_control/cartpole-three_poles-v0", "--method", "bae", "--no-cuda"]
    first = train(tmp_path / "a", *flags, "--seed", "3")
    second = train(tmp_path / "b", *flags, "--seed", "3")
    third = train(tmp_path / "c", *flags, "--seed", "4")
    for tag in ["losses/value_loss", "losses/policy_loss", "losses/approx_kl", "charts/bae_value_gap"]:
        assert first[tag][0] == second[tag][0], tag
    assert first["losses/value_loss"][0] != third["losses/value_loss"][0]


def test_bae_value_targets_differ(tmp_path):
    losses = {target: train(tmp_path / target, "--method", "bae", "--bae-value-target", target)["losses/value_loss"][0]
              for target in ("mean", "clean", "original")}
    assert len(set(losses.values())) == 3


@pytest.mark.parametrize("flags,message", [
    (["--env-id", "dm_control/quadruped-runn-v0"], "unknown environment id 'dm_control/quadruped-runn-v0'"),
    (["--method", "ppo"], "invalid choice: 'ppo'"),
    (["--aug", "cutout_color"], "augmentation 'cutout_color' is for image observations"),
    (["--aug", "nope"], "unknown augmentation 'nope'"),
    (["--num-minibatches", "3"], "--num-minibatches 3 does not divide the batch"),
    (["--num-steps", "0"], "--num-steps must be positive"),
    (["--num-envs", "-2"], "--num-envs must be positive"),
    (["--total-timesteps", "100"], "less than one rollout"),
    (["--aug-low", "2", "--aug-high", "1"], "--aug-low 2.0 is above --aug-high 1.0"),
])
def test_bad_input_one_error_line_exit_2_before_any_env(flags, message, monkeypatch, capsys):
    err = usage_error_lines(ppo_continuous_bae.main, flags, monkeypatch, capsys, [(ppo_continuous_bae, "make_vector_env")])
    assert len(err) == 1 and message in err[0], err


def test_cli_error_from_a_fresh_process():
    result = subprocess.run([sys.executable, "ppo_continuous_bae.py", "--num-steps", "0"],
                            cwd=ROOT, capture_output=True, text=True)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        "ppo_continuous_bae.py: error: --num-steps must be positive, got 0 (see --help)"]


def test_help_lists_methods_and_augmentations():
    result = subprocess.run([sys.executable, "ppo_continuous_bae.py", "--help"], cwd=ROOT,
                            capture_output=True, text=True)
    assert result.returncode == 0
    for word in ["--method", "{gae,bae,rad,drac}", "amplitude_scale", "gaussian_noise", "--bae-value-target"]:
        assert word in result.stdout
