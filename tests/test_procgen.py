"""ppo_procgen_bae.py: the gymnasium adapter, the level protocol and tiny training runs."""

import math
import os
import subprocess
import sys

import numpy as np
import pytest
import torch

import ppo_procgen_bae
from conftest import BAE_TAGS, read_scalars, usage_error_lines, video_frames

TINY = [
    "--num-envs",
    "4",
    "--num-steps",
    "32",
    "--num-minibatches",
    "2",
    "--update-epochs",
    "1",
    "--total-timesteps",
    "512",
    "--num-eval-envs",
    "4",
    "--eval-every",
    "2",
    "--eval-steps",
    "100",
]


@pytest.mark.slow
@pytest.mark.parametrize("method", ppo_procgen_bae.METHODS)
def test_every_method_trains_and_logs_train_and_test_scalars(tmp_path, method):
    ppo_procgen_bae.main(
        [
            *TINY,
            "--env-id",
            "starpilot",
            "--method",
            method,
            "--seed",
            "2",
            "--run-dir",
            str(tmp_path),
            "--run-name",
            "run",
        ]
    )
    scalars = read_scalars(os.path.join(tmp_path, "run"))
    tags = [
        "losses/value_loss",
        "losses/policy_loss",
        "losses/entropy",
        "losses/approx_kl",
        "losses/clipfrac",
        "losses/explained_variance",
        "charts/SPS",
        "charts/learning_rate",
    ]
    tags += {"bae": BAE_TAGS, "drac": ["losses/drac_policy_reg", "losses/drac_value_reg"]}.get(method, [])
    for tag in tags:
        assert [step for step, _ in scalars[tag]] == [128, 256, 384, 512], tag
        assert all(math.isfinite(v) for _, v in scalars[tag]), tag
    for tag in ["charts/episodic_return", "charts/test_episodic_return", "charts/test_episodic_length"]:
        assert scalars[tag] and all(math.isfinite(v) for _, v in scalars[tag]), tag


@pytest.mark.slow
def test_capture_video_writes_decodable_videos(tmp_path, capsys):
    ppo_procgen_bae.main(
        [
            *TINY,
            "--total-timesteps",
            "256",
            "--env-id",
            "starpilot",
            "--capture-video",
            "--video-max-steps",
            "40",
            "--run-dir",
            str(tmp_path),
            "--run-name",
            "run",
        ]
    )
    printed = [line for line in capsys.readouterr().out.splitlines() if line.startswith("video: ")]
    videos = sorted((tmp_path / "run" / "videos").iterdir())
    assert [v.name for v in videos] == ["update_000001.mp4", "update_000002.mp4"]
    for video, line in zip(videos, printed, strict=True):
        frames, size = video_frames(video)
        assert f"{video} ({frames} frames" in line and 2 <= frames <= 41 and size == (512, 512)
    # The videos' own env and generator leave training alone: the same losses without them.
    ppo_procgen_bae.main(
        [*TINY, "--total-timesteps", "256", "--env-id", "starpilot", "--run-dir", str(tmp_path), "--run-name", "plain"]
    )
    with_video, without = (read_scalars(os.path.join(tmp_path, name)) for name in ("run", "plain"))
    for tag in ["losses/value_loss", "losses/policy_loss", "losses/approx_kl", "charts/bae_value_gap"]:
        assert with_video[tag] == without[tag], tag


def parsed(*flags):
    return ppo_procgen_bae.parse_args(["--env-id", "miner", "--num-envs", "8", "--num-eval-envs", "8", *flags])


def test_training_uses_levels_0_to_200_and_testing_the_full_distribution():
    args = parsed()
    train_seeds, test_seeds = set(), set()
    for make, seen in ((ppo_procgen_bae.make_train_envs, train_seeds), (ppo_procgen_bae.make_test_envs, test_seeds)):
        envs = make(args, seed=1)
        _, info = envs.reset()
        seen.update(info["level_seed"])
        rng = np.random.default_rng(0)
        for _ in range(600):
            _, _, _, _, info = envs.step(rng.integers(0, 15, size=8))
            seen.update(info["level_seed"])
        envs.close()
    assert len(train_seeds) > 8 and min(train_seeds) >= 0 and max(train_seeds) < 200
    assert len(test_seeds) > 8 and sum(s >= 200 for s in test_seeds) >= len(test_seeds) - 1


def test_logged_return_is_the_sum_of_that_episodes_raw_rewards(monkeypatch):
    raw = []
    step = ppo_procgen_bae.ProcgenVectorEnv.step

    def recording_step(self, actions):
        out = step(self, actions)
        raw.append((out[1].copy(), out[2].copy()))
        return out

    monkeypatch.setattr(ppo_procgen_bae.ProcgenVectorEnv, "step", recording_step)
    envs = ppo_procgen_bae.make_train_envs(parsed("--env-id", "starpilot"), seed=1)
    envs.reset()
    running, checked = np.zeros(8), 0
    rng = np.random.default_rng(1)
    for _ in range(400):
        _, reward, terminated, truncated, info = envs.step(rng.integers(0, 15, size=8))
        raw_reward, raw_done = raw[-1]
        running += raw_reward
        assert np.array_equal(terminated | truncated, raw_done)
        if "episode" in info:
            for i in np.flatnonzero(info["_episode"]):
                assert info["episode"]["r"][i] == pytest.approx(running[i], abs=1e-4)
                checked += 1
        running[raw_done] = 0  # SAME_STEP: the next step belongs to the new episode
        assert np.all(np.abs(reward) <= 10)  # normalised and clipped for learning
    envs.close()
    assert checked > 5


def test_observations_are_uint8_nhwc_and_model_takes_them():
    envs = ppo_procgen_bae.make_train_envs(parsed(), seed=1)
    obs, _ = envs.reset()
    assert obs.shape == (8, 64, 64, 3) and obs.dtype == np.uint8
    import torch

    agent = ppo_procgen_bae.Agent(15).to(memory_format=torch.channels_last)
    logits, values = agent(torch.as_tensor(obs))
    assert logits.shape == (8, 15) and values.shape == (8,) and logits.dtype == torch.float32
    with torch.autocast("cpu", dtype=torch.bfloat16):
        logits_bf16, _ = agent(torch.as_tensor(obs))
    assert logits_bf16.dtype == torch.float32
    torch.testing.assert_close(logits_bf16, logits, atol=0.05, rtol=0.05)
    envs.close()


@pytest.mark.parametrize(
    "flags,message",
    [
        (["--env-id", "starpilott"], "argument --env-id: invalid choice: 'starpilott'"),
        (["--aug", "amplitude_scale"], "augmentation 'amplitude_scale' is for vector observations"),
        (["--num-levels", "-5"], "argument --num-levels: must be in [0, 2147483648), got -5"),
        (["--num-minibatches", "7"], "does not divide the batch"),
        (["--distribution-mode", "medium"], "invalid choice: 'medium'"),
        (["--aug-box-min", "30", "--aug-box-max", "10"], "--aug-box-min 30 is above --aug-box-max 10"),
        (
            ["--aug-pad", "2"],
            "--aug-pad does not apply to augmentation cutout_color (it takes: --aug-box-min, --aug-box-max",
        ),
        (["--aug", "flip", "--aug-p", "1.5"], "argument --aug-p: must be in [0, 1], got 1.5"),
        (["--aug", "random_conv", "--aug-kernel-size", "4"], "random_conv's kernel_size must be odd"),
        (["--aug", "random_conv", "--aug-kernel-size", "0"], "argument --aug-kernel-size: must be in [1, 64], got 0"),
    ],
)
def test_bad_input_one_error_line_exit_2_before_any_env(flags, message, monkeypatch, capsys):
    err = usage_error_lines(
        ppo_procgen_bae.main,
        flags,
        monkeypatch,
        capsys,
        [(ppo_procgen_bae, "make_train_envs"), (ppo_procgen_bae, "make_test_envs")],
    )
    assert len(err) == 1 and message in err[0], err


@pytest.mark.slow
def test_the_default_precision_is_the_machines_fastest_logged_per_update_and_chosen_again_on_resume(
    tmp_path, monkeypatch
):
    """Without --bf16 / --no-bf16 a run takes bf16 where the CPU runs it natively and float32 elsewhere, at every
    start and resume: charts/bf16 says which each update ran in, and every start logs its platform."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    monkeypatch.setattr(ppo_procgen_bae.torch.cuda, "is_available", lambda: False)
    flags = [*TINY[:-8], "--num-eval-envs", "2", "--eval-steps", "8", "--run-dir", str(tmp_path), "--run-name", "run"]
    for native, updates in ((False, 2), (True, 4)):
        monkeypatch.setattr(ppo_procgen_bae, "cpu_has_native_bf16", lambda: native)
        resume = ["--resume", "auto"] if native else []
        ppo_procgen_bae.main([*flags, "--total-timesteps", str(128 * updates), "--checkpoint-every", "1", *resume])
    assert read_scalars(str(tmp_path / "run"))["charts/bf16"] == [(128, 0.0), (256, 0.0), (384, 1.0), (512, 1.0)]
    events = EventAccumulator(str(tmp_path / "run"), size_guidance={"tensors": 0})
    events.Reload()
    starts = [(e.step, e.tensor_proto.string_val[0].decode()) for e in events.Tensors("platform/text_summary")]
    assert [step for step, _ in starts] == [0, 257]
    assert starts[0][1].endswith("device cpu, bf16 False") and starts[1][1].endswith("device cpu, bf16 True")
    assert starts[0][1].startswith("cpu ") and "cpu_capability " in starts[0][1]


@pytest.mark.parametrize("native", [False, True])
def test_bf16_on_a_cpu_without_native_bf16_warns_once(native, monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(ppo_procgen_bae, "cpu_has_native_bf16", lambda: native)
    monkeypatch.setattr(ppo_procgen_bae.torch.cuda, "is_available", lambda: False)

    class Built(Exception):
        pass

    def stop(*args, **kwargs):
        raise Built

    monkeypatch.setattr(ppo_procgen_bae, "make_train_envs", stop)
    with pytest.raises(Built):
        ppo_procgen_bae.main(["--bf16", "--run-dir", str(tmp_path)])
    warnings = [line for line in capsys.readouterr().err.splitlines() if "bfloat16" in line]
    if native:
        assert warnings == []
    else:
        assert len(warnings) == 1 and "float32 is faster" in warnings[0], warnings


@pytest.mark.slow
def test_update_chunks_accumulate_the_whole_minibatch_gradient_and_statistics(tmp_path, monkeypatch):
    """With the same seed the first minibatch is the same samples; its gradient accumulated over
    chunks equals the whole minibatch's, and every logged statistic of the first update is the
    whole minibatch's, not the last chunk's."""
    gradients = []  # at each gradient step, before clipping
    clip = torch.nn.utils.clip_grad_norm_

    def recording_clip(parameters, *args, **kwargs):
        parameters = list(parameters)
        gradients.append([p.grad.clone() for p in parameters])
        return clip(parameters, *args, **kwargs)

    monkeypatch.setattr(torch.nn.utils, "clip_grad_norm_", recording_clip)
    # gae: nothing random in the update, so the two runs' first minibatch steps see the same data. float32: where
    # the CPU has native bf16 the default is bf16, whose rounding differs more between chunk sizes than 1e-4.
    flags = [*TINY, "--total-timesteps", "256", "--method", "gae", "--seed", "5", "--run-dir", str(tmp_path)]
    flags.append("--no-bf16")
    ppo_procgen_bae.main([*flags, "--run-name", "whole"])
    whole_gradient = gradients[0]
    gradients.clear()
    ppo_procgen_bae.main([*flags, "--run-name", "chunked", "--update-chunk", "24"])  # chunks of 24, 24, 16
    chunked_gradient = gradients[0]
    for whole, chunked in zip(whole_gradient, chunked_gradient, strict=True):
        torch.testing.assert_close(chunked, whole, rtol=1e-4, atol=1e-6)
    assert max(g.abs().max().item() for g in whole_gradient) > 1e-3

    scalars = {name: read_scalars(os.path.join(tmp_path, name)) for name in ("whole", "chunked")}
    for tag in [
        "losses/policy_loss",
        "losses/value_loss",
        "losses/entropy",
        "losses/approx_kl",
        "losses/old_approx_kl",
        "losses/clipfrac",
    ]:
        assert scalars["chunked"][tag][0][1] == pytest.approx(scalars["whole"][tag][0][1], rel=1e-3, abs=1e-6), tag


def test_chunk_defaults_depend_on_the_device():
    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    default = ppo_procgen_bae.parse_args([])
    assert ppo_procgen_bae.chunk_sizes(default, cpu) == (128, 512)
    assert ppo_procgen_bae.chunk_sizes(default, cuda) == (2048, default.minibatch_size) == (2048, 2048)
    given = ppo_procgen_bae.parse_args(["--bae-chunk", "500", "--update-chunk", "100"])
    assert ppo_procgen_bae.chunk_sizes(given, cpu) == ppo_procgen_bae.chunk_sizes(given, cuda) == (500, 100)


class PlainImpalaCNN(torch.nn.Module):
    """The IMPALA CNN written plainly, every op out of place: the reference for the agent's in-place forms."""

    def __init__(self, agent):
        super().__init__()
        self.agent = agent

    def forward(self, images):
        x = images.permute(0, 3, 1, 2).float() / 255.0
        for seq in self.agent.network[:3]:
            x = torch.nn.functional.max_pool2d(seq.conv(x), kernel_size=3, stride=2, padding=1)
            for block in (seq.res0, seq.res1):
                x = x + block.conv1(torch.relu(block.conv0(torch.relu(x))))
        hidden = torch.relu(self.agent.network[5](torch.relu(x.flatten(1))))
        return self.agent.actor(hidden).float(), self.agent.critic(hidden).squeeze(-1).float()


@pytest.mark.parametrize("bf16", [False, True])
def test_the_agent_computes_the_plain_cnns_outputs_and_gradients_bit_for_bit(bf16):
    torch.manual_seed(0)
    agent = ppo_procgen_bae.Agent(15).to(memory_format=torch.channels_last)
    images = torch.randint(0, 256, (8, 64, 64, 3), dtype=torch.uint8)
    results = []
    for model in (agent, PlainImpalaCNN(agent)):
        agent.zero_grad()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            logits, values = model(images)
        (logits.logsumexp(-1).mean() + values.square().mean()).backward()
        results.append([logits, values, *(p.grad.clone() for p in agent.parameters())])
    assert len(results[0]) == 2 + len(list(agent.parameters()))
    for new, plain in zip(*results):
        assert torch.equal(new, plain)


FAULTS_OF_REALLOCATING = """
import resource, sys, torch, ppo_procgen_bae

def faults_of_reallocating():  # minor page faults of four 64 MB tensors, each made after the last is freed
    torch.ones(64, 2**20, dtype=torch.uint8)
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(4):
        torch.ones(64, 2**20, dtype=torch.uint8)
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before

default = faults_of_reallocating()
ppo_procgen_bae.keep_freed_memory()
faults_of_reallocating()
print(default, faults_of_reallocating())
"""


@pytest.mark.skipif(ppo_procgen_bae.platform.libc_ver()[0] != "glibc", reason="mallopt is glibc's")
def test_freed_memory_stays_in_the_heap_so_large_tensors_are_not_paged_in_again():
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = subprocess.run(
        [sys.executable, "-c", FAULTS_OF_REALLOCATING], cwd=root, capture_output=True, text=True, check=True
    )
    default, kept = map(int, out.stdout.split())
    pages = 4 * 64 * 2**20 // os.sysconf("SC_PAGE_SIZE")
    assert default >= pages // 2  # glibc maps and unmaps each one: its pages are faulted in anew
    assert kept < pages // 20
