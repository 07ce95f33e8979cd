"""ppo_continuous_bae.py end to end at tiny sizes."""

import glob
import importlib.util
import math
import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch
from scipy import stats

import ppo_continuous_bae
from conftest import BAE_TAGS, ROOT, read_scalars, usage_error_lines, video_frames

# Tiny runs skip torch.compile (a compile per run would dominate them); the compiled update is
# checked against an eager reference below, and one tiny run trains with it.
TINY = [
    "--num-steps",
    "64",
    "--num-minibatches",
    "2",
    "--update-epochs",
    "2",
    "--total-timesteps",
    "128",
    "--no-compile",
]
ENVS = [
    "dm_control/cartpole-three_poles-v0",
    "dm_control/quadruped-run-v0",
    "HalfCheetahBulletEnv-v0",
    "MinitaurBulletEnv-v0",
]  # the paper's four continuous tasks
LOSSES = [
    "losses/value_loss",
    "losses/policy_loss",
    "losses/entropy",
    "losses/approx_kl",
    "losses/clipfrac",
    "charts/SPS",
    "charts/learning_rate",
]


def train(tmp_path, *flags):
    name = "run"
    ppo_continuous_bae.main([*TINY, "--run-dir", str(tmp_path), "--run-name", name, *flags])
    return read_scalars(os.path.join(tmp_path, name))


@pytest.mark.slow
@pytest.mark.parametrize("env_id", ENVS)
@pytest.mark.parametrize("method", ppo_continuous_bae.METHODS)
def test_every_method_trains_and_logs_finite_scalars(tmp_path, env_id, method):
    scalars = train(tmp_path, "--env-id", env_id, "--method", method)
    for tag in (
        LOSSES
        + (BAE_TAGS if method == "bae" else [])
        + (["losses/drac_policy_reg", "losses/drac_value_reg"] if method == "drac" else [])
    ):
        assert [step for step, _ in scalars[tag]] == [64, 128], tag
        assert all(math.isfinite(v) for _, v in scalars[tag]), tag
    if method == "bae":
        assert all(v > 0 for _, v in scalars["charts/bae_value_gap"])
        assert all(0 < v < 1 for _, v in scalars["charts/bae_advantage_distance"])
        assert all(0 < v < 1 for _, v in scalars["charts/bae_advantage_correlation"])
        assert all(0 <= v < 0.5 for _, v in scalars["charts/bae_advantage_sign_flips"])


def reference_epoch(agent, batch, order, minibatch_size, args, drac_obs, drac_noise):
    """One PPO epoch written plainly: CleanRL's loss, loss.backward(), clip_grad_norm_, torch.optim.Adam."""
    optimizer = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5)
    for start in range(0, len(order), minibatch_size):
        idx = order[start : start + minibatch_size]
        obs, actions = batch["obs"][idx], batch["actions"][idx]
        mean = agent.actor_mean(obs)
        dist = torch.distributions.Normal(mean, agent.actor_logstd.expand_as(mean).exp())
        value = agent.critic(obs).squeeze(-1)
        logratio = dist.log_prob(actions).sum(-1) - batch["logprobs"][idx]
        ratio = logratio.exp()
        adv = batch["advantages"][idx]
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        pg_loss = torch.max(-adv * ratio, -adv * torch.clamp(ratio, 1 - args.clip_coef, 1 + args.clip_coef)).mean()
        old_value, target = batch["values"][idx], batch["returns"][idx]
        clipped = old_value + torch.clamp(value - old_value, -args.clip_coef, args.clip_coef)
        v_loss = 0.5 * torch.max((value - target) ** 2, (clipped - target) ** 2).mean()
        loss = pg_loss - args.ent_coef * dist.entropy().sum(-1).mean() + args.vf_coef * v_loss
        if args.method == "drac":
            sampled = (mean + dist.stddev * drac_noise[idx]).detach()
            aug_mean = agent.actor_mean(drac_obs[idx])
            aug_dist = torch.distributions.Normal(aug_mean, agent.actor_logstd.expand_as(aug_mean).exp())
            policy_reg = -aug_dist.log_prob(sampled).sum(-1).mean()
            value_reg = 0.5 * ((agent.critic(drac_obs[idx]).squeeze(-1) - value.detach()) ** 2).mean()
            loss = loss + args.drac_coef * (policy_reg + value_reg)
        optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm)
        optimizer.step()


@pytest.mark.parametrize("compiled", [False, pytest.param(True, marks=pytest.mark.slow)], ids=["eager", "compiled"])
@pytest.mark.parametrize("method", ["gae", "drac"])
def test_update_path_matches_an_eager_reference(method, compiled):
    """The script's minibatch step, over one epoch of a rollout-shaped batch in a fixed order,
    leaves the same parameters as a plain eager PPO epoch."""
    args = ppo_continuous_bae.parse_args(["--method", method, "--num-steps", "512"])
    torch.manual_seed(0)
    batch_size, obs_dim, act_dim = 512, 15, 3
    agent = ppo_continuous_bae.Agent(obs_dim, act_dim)
    with torch.no_grad():
        agent.actor_logstd.fill_(-0.5)
        obs = torch.randn(batch_size, obs_dim)
        mean = agent.actor_mean(obs)
        actions = mean + 0.6 * torch.randn_like(mean)
        batch = {
            "obs": obs,
            "actions": actions,
            "logprobs": agent.get_dist(obs).log_prob(actions).sum(-1) + 0.1 * torch.randn(batch_size),
            "advantages": torch.randn(batch_size),
            "returns": torch.randn(batch_size),
            "values": agent.get_value(obs) + 0.3 * torch.randn(batch_size),
        }
    drac_obs, drac_noise = obs * (0.6 + 0.6 * torch.rand_like(obs)), torch.randn_like(actions)
    order = torch.randperm(batch_size)
    initial = {name: param.detach().clone() for name, param in agent.named_parameters()}
    reference = ppo_continuous_bae.Agent(obs_dim, act_dim)
    reference.load_state_dict(agent.state_dict())
    reference_epoch(reference, batch, order, args.minibatch_size, args, drac_obs, drac_noise)

    step = (
        ppo_continuous_bae.compile_minibatch_step(torch.device("cpu"))
        if compiled
        else ppo_continuous_bae.minibatch_step
    )
    adam_state = ppo_continuous_bae.new_adam_state(agent)
    if method == "drac":
        batch.update(drac_obs=drac_obs, drac_noise=drac_noise)
    for start in range(0, batch_size, args.minibatch_size):
        step(
            agent, adam_state, torch.tensor(args.learning_rate), batch, order[start : start + args.minibatch_size], args
        )
    for (name, param), expected in zip(agent.named_parameters(), reference.parameters()):
        torch.testing.assert_close(param.detach(), expected.detach(), rtol=0, atol=1e-5, msg=name)
        assert (expected - initial[name]).abs().max() > 1e-3, f"{name} did not move"
    assert adam_state["step"].item() == batch_size // args.minibatch_size


def test_rollout_actor_samples_the_agents_gaussian():
    torch.manual_seed(0)
    agent = ppo_continuous_bae.Agent(5, 2)
    with torch.no_grad():
        agent.actor_logstd.copy_(torch.tensor([[-1.0, 0.3]]))
        for layer in agent.actor_mean:
            if isinstance(layer, torch.nn.Linear):
                layer.weight.normal_()  # a mean far from zero, unlike the initial policy's
    actor = ppo_continuous_bae.NumpyActor(agent)
    obs = np.random.default_rng(0).standard_normal((4, 5)).astype(np.float32)
    with torch.no_grad():
        expected_mean = agent.actor_mean(torch.as_tensor(obs)).numpy()
    np.testing.assert_allclose(actor.mean(obs), expected_mean, rtol=1e-5, atol=1e-6)
    assert np.abs(expected_mean).max() > 0.5

    samples = np.stack([actor.sample(obs, np.random.default_rng(seed)) for seed in range(4000)])  # [S, 4, 2]
    assert samples.dtype == np.float32 and samples.shape == (4000, 4, 2)
    std = np.exp([-1.0, 0.3])
    z = (samples - expected_mean) / std
    for i in range(4):
        for j in range(2):
            assert stats.kstest(z[:, i, j], "norm").pvalue > 1e-3, (i, j)
    # A fixed seed gives the same actions; another seed other actions.
    first = actor.sample(obs, np.random.default_rng(7))
    np.testing.assert_array_equal(first, actor.sample(obs, np.random.default_rng(7)))
    assert not np.array_equal(first, actor.sample(obs, np.random.default_rng(8)))


@pytest.mark.slow
def test_track_writes_an_offline_wandb_run_with_the_logs_config_and_videos(tmp_path):
    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true"}
    result = subprocess.run(
        [
            sys.executable,
            os.path.join(ROOT, "ppo_continuous_bae.py"),
            *TINY,
            "--track",
            "--wandb-project-name",
            "tests",
            "--capture-video",
            "--video-max-steps",
            "10",
            "--run-dir",
            str(tmp_path / "runs"),
            "--run-name",
            "run",
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert result.returncode == 0, result.stderr
    [run] = glob.glob(str(tmp_path / "runs" / "wandb" / "offline-run-*"))  # beside the run folders
    assert not os.path.exists(tmp_path / "wandb")  # not in the working folder
    [events] = glob.glob(os.path.join(run, "files", "**", "events.out.tfevents.*"), recursive=True)
    assert [step for step, _ in read_scalars(os.path.dirname(events))["losses/value_loss"]] == [64, 128]
    [record] = glob.glob(os.path.join(run, "run-*.wandb"))
    data = open(record, "rb").read()
    assert b"learning_rate" in data and b"bae_value_target" in data and b"tests" in data
    uploaded = glob.glob(os.path.join(run, "files", "media", "videos", "**", "*.mp4"), recursive=True)
    assert len(uploaded) == 2 and all(video_frames(path)[0] == 11 for path in uploaded)  # updates 1 and 2


def test_track_without_wandb_is_refused_with_one_line(monkeypatch, capsys):
    find_spec = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "wandb" else find_spec(name, *a))
    err = usage_error_lines(
        ppo_continuous_bae.main, ["--track"], monkeypatch, capsys, [(ppo_continuous_bae, "make_vector_env")]
    )
    assert len(err) == 1 and "pip install wandb" in err[0], err


@pytest.mark.slow
@pytest.mark.parametrize(
    "env_id", ["dm_control/cartpole-three_poles-v0", "dm_control/quadruped-run-v0", "HalfCheetahBulletEnv-v0"]
)
def test_capture_video_writes_decodable_videos_and_leaves_training_alone(tmp_path, env_id, capsys):
    flags = ["--env-id", env_id, "--method", "bae", "--seed", "3"]
    with_video = train(tmp_path / "video", *flags, "--capture-video", "--video-max-steps", "30")
    printed = [line for line in capsys.readouterr().out.splitlines() if line.startswith("video: ")]
    videos = sorted((tmp_path / "video" / "run" / "videos").iterdir())
    assert [v.name for v in videos] == ["update_000001.mp4", "update_000002.mp4"]  # the first update and the last
    for video, line in zip(videos, printed, strict=True):
        frames, size = video_frames(video)
        assert f"{video} ({frames} frames" in line
        assert 2 <= frames <= 31 and size == ppo_continuous_bae.VIDEO_SIZE  # the reset frame and up to 30 steps
        if env_id.startswith("dm_control"):
            assert frames == 31  # its episodes last 1000 steps
            # the environment's own rate: a control step of 0.01 s (Cartpole) or 0.02 s (Quadruped)
            assert video_frames(video, fps=True)[2] == (100 if "cartpole" in env_id else 50)
    without = train(tmp_path / "plain", *flags)
    for tag in ["losses/value_loss", "losses/policy_loss", "losses/approx_kl", "charts/bae_value_gap"]:
        assert with_video[tag] == without[tag], tag


def test_capture_video_of_an_environment_that_cannot_render_is_refused_before_training(tmp_path, capsys):
    gym.register("tests/NoRender-v0", entry_point=ShortEpisodes)
    with pytest.raises(SystemExit) as stop:
        train(tmp_path, "--env-id", "tests/NoRender-v0", "--capture-video")
    err = capsys.readouterr().err.strip().splitlines()
    assert stop.value.code == 2 and len(err) == 1 and "--capture-video: cannot render tests/NoRender-v0" in err[0], err
    assert not os.path.exists(tmp_path / "run")  # nothing trained or logged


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


@pytest.mark.slow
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


@pytest.mark.slow
def test_same_seed_gives_identical_first_update(tmp_path):
    flags = ["--env-id", "dm_control/cartpole-three_poles-v0", "--method", "bae", "--no-cuda"]
    first = train(tmp_path / "a", *flags, "--seed", "3")
    second = train(tmp_path / "b", *flags, "--seed", "3")
    third = train(tmp_path / "c", *flags, "--seed", "4")
    for tag in ["losses/value_loss", "losses/policy_loss", "losses/approx_kl", "charts/bae_value_gap"]:
        assert first[tag][0] == second[tag][0], tag
    assert first["losses/value_loss"][0] != third["losses/value_loss"][0]


@pytest.mark.parametrize(
    "flags,message",
    [
        (["--env-id", "dm_control/quadruped-runn-v0"], "unknown environment id 'dm_control/quadruped-runn-v0'"),
        (["--method", "ppo"], "invalid choice: 'ppo'"),
        (["--aug", "cutout_color"], "augmentation 'cutout_color' is for image observations"),
        (["--aug", "nope"], "unknown augmentation 'nope'"),
        (["--num-minibatches", "3"], "--num-minibatches 3 does not divide the batch"),
        (["--num-steps", "0"], "argument --num-steps: must be in [1, 1000000], got 0"),
        (["--total-timesteps", "100"], "less than one rollout"),
        (["--aug-low", "2", "--aug-high", "1"], "--aug-low 2.0 is above --aug-high 1.0"),
        (
            ["--aug-std", "0.5"],
            "--aug-std does not apply to augmentation amplitude_scale "
            "(it takes: --aug-low, --aug-high, --aug-per-sample)",
        ),
        (["--aug", "gaussian_noise", "--aug-high", "2"], "--aug-high does not apply to augmentation gaussian_noise"),
        (
            ["--aug", "gaussian_noise", "--no-aug-per-sample"],
            "--aug-per-sample does not apply to augmentation gaussian_noise",
        ),
    ],
)
def test_bad_input_one_error_line_exit_2_before_any_env(flags, message, monkeypatch, capsys):
    err = usage_error_lines(
        ppo_continuous_bae.main, flags, monkeypatch, capsys, [(ppo_continuous_bae, "make_vector_env")]
    )
    assert len(err) == 1 and message in err[0], err


@pytest.mark.slow
def test_a_minitaur_run_exits_without_a_traceback(tmp_path):
    # pybullet's client, left to interpreter exit, printed "Exception ignored in BulletClient.__del__".
    result = subprocess.run(
        [
            sys.executable,
            "ppo_continuous_bae.py",
            *TINY,
            "--env-id",
            "MinitaurBulletEnv-v0",
            "--run-dir",
            str(tmp_path),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr and "Exception ignored" not in result.stderr, result.stderr


def test_cli_error_from_a_fresh_process():
    result = subprocess.run(
        [sys.executable, "ppo_continuous_bae.py", "--num-steps", "0"], cwd=ROOT, capture_output=True, text=True
    )
    assert result.returncode == 2
    assert result.stderr.strip().splitlines() == [
        "ppo_continuous_bae.py: error: argument --num-steps: must be in [1, 1000000], got 0 (see --help)"
    ]


def test_help_lists_methods_and_augmentations():
    result = subprocess.run(
        [sys.executable, "ppo_continuous_bae.py", "--help"], cwd=ROOT, capture_output=True, text=True
    )
    assert result.returncode == 0
    for word in ["--method", "{gae,bae,rad,drac}", "amplitude_scale", "gaussian_noise", "--bae-value-target"]:
        assert word in result.stdout


def test_the_import_torch_compile_makes_prints_no_deprecation_warnings():
    # torch.compile imports torch.utils.mkldnn, whose ScriptModules warned 14 lines at the start of every run.
    code = "import ppo_continuous_bae, torch.fx.experimental.optimization"
    result = subprocess.run(
        [sys.executable, "-W", "always::DeprecationWarning", "-c", code], cwd=ROOT, capture_output=True, text=True
    )
    assert result.returncode == 0 and "script_method" not in result.stderr, result.stderr


@pytest.mark.parametrize("module", ["ppo_continuous_bae", "ppo_procgen_bae"])
def test_an_updates_non_finite_loss_terms_or_parameters_are_named(module):
    module, agent = importlib.import_module(module), torch.nn.Linear(2, 1)
    finite = {"loss": torch.tensor(1.0), "value_loss": torch.tensor(1.0), "entropy": torch.tensor(2.0)}
    module.check_finite([finite, finite], agent, 3, None)  # all finite: no stop
    inf_loss = {**finite, "loss": torch.tensor(float("inf"))}
    with pytest.raises(SystemExit) as stop:
        module.check_finite([finite, inf_loss], agent, 3, "update_000002.pt")
    assert "non-finite loss (every term finite) at update 3; stopped, last good checkpoint" in str(stop.value.code)
    nan_term = {**inf_loss, "value_loss": torch.tensor(float("nan"))}
    with pytest.raises(SystemExit) as stop:
        module.check_finite([finite, nan_term, inf_loss], agent, 3, None)  # the first bad minibatch's terms
    assert "non-finite value_loss at update 3" in str(stop.value.code)
    with torch.no_grad():
        agent.weight[0, 1] = float("nan")
    with pytest.raises(SystemExit) as stop:
        module.check_finite([finite], agent, 3, None)
    assert "non-finite parameters after update 3" in str(stop.value.code)


def test_an_environment_without_continuous_actions_is_one_error_line_exit_2(tmp_path, capsys):
    """Known only once built: the environment is closed again and the run refused like any bad input."""
    with pytest.raises(SystemExit) as exit_info:
        ppo_continuous_bae.main(["--env-id", "CartPole-v1", "--run-dir", str(tmp_path)])
    assert exit_info.value.code == 2
    assert capsys.readouterr().err.strip().splitlines() == [
        "ppo_continuous_bae.py: error: CartPole-v1 has no continuous (Box) action space (see --help)"
    ]
    assert list(tmp_path.iterdir()) == []  # nothing written
