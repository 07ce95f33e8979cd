"""PPO with GAE, BAE, RAD or DrAC on Procgen, IMPALA CNN, train on 200 levels / test on all.

One file, in the order it runs: the flags (the hyperparameters), the agent, the rollout's values and advantages, the
PPO update, main() (the training loop), the environments and the test levels; last the plumbing both scripts share,
the same in each: flag checks, run folders, checkpoints, logging. ``--method`` changes the code at the four places
marked ``[method]``: rollout_value_sets (BAE's augmented values), main's advantages
(advantage.advantages_and_targets), minibatch_step (RAD's augmented chunks) and ppo_loss (DrAC's regulariser); flags
and TensorBoard names match ppo_continuous_bae.py.
"""

import argparse
import contextlib
import ctypes
import difflib
import errno
import fcntl
import glob
import hashlib
import importlib.util
import io
import netrc
import numbers
import os
import platform
import random
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import warnings
import zipfile
from collections import deque

import gymnasium as gym
import numpy as np
import torch
import torch.nn as nn
from torch.distributions import Categorical
from torch.utils.tensorboard import SummaryWriter

import augmentations
from advantage import advantages_and_targets, bae_diagnostics

PROG = "ppo_procgen_bae.py"
METHODS = ("gae", "bae", "rad", "drac")  # a new method: its name here, its code at each [method]
AUG_KIND = "image"
METHOD_AUG_DEFAULTS = {}  # every method augments with the augmentation's own parameters
RETURN_WINDOW = 100  # episodes whose mean return each update prints
RETURN_DECIMALS = 2
RESUMED_EPISODES = "the episodes in progress go on"  # procgen saves each game's state (env_state)
SEED_RANGE = "[0, 1073741824)"  # procgen seeds are C ints; the test levels add 10,000
TEST_SEED_OFFSET = 10_000  # the test levels' environments are seeded from --seed + 10,000
OWN_RESUMABLE = {"bae_chunk", "update_chunk", "bf16"}  # arguments a resume may change besides the shared ones
GAMES = tuple(
    "bigfish bossfight caveflyer chaser climber coinrun dodgeball fruitbot heist jumper leaper maze miner ninja "
    "plunder starpilot".split()
)
MODES = ("easy", "hard", "extreme", "memory", "exploration")


# Arguments


def build_parser():
    return flag_parser(
        [
            ("--env-id", GAMES, "starpilot", "Procgen game"),
            ("--distribution-mode", MODES, "easy", "Procgen difficulty"),
            ("--num-levels", Number(int, "[0, 2147483648)"), 200, "training levels (0: all)"),
            ("--start-level", Number(int, "[0, 2147483648)"), 0, "first training level"),
            ("--method", METHODS, "bae", "advantage estimator / augmentation baseline"),
            ("--seed", Number(int, SEED_RANGE), 1, "seed of python, numpy, torch and the environments"),
            ("--total-timesteps", TIMESTEPS, 25_000_000, "environment steps to train for"),
            ("--num-envs", MANY, 64, "parallel training environments"),
            ("--num-steps", COUNT, 256, "steps per environment per rollout"),
            ("--num-minibatches", COUNT, 8, "minibatches per epoch"),
            ("--update-epochs", COUNT, 3, "epochs over each rollout"),
            ("--learning-rate", Number(float, "(0, 10]"), 5e-4, "Adam learning rate"),
            ("--anneal-lr", SWITCH, False, "anneal the learning rate linearly to 0"),
            ("--gamma", Number(float, "(0, 1]"), 0.999, "discount factor"),
            ("--gae-lambda", Number(float, "[0, 1]"), 0.95, "lambda of GAE and BAE"),
            ("--norm-adv", SWITCH, True, "normalise advantages per minibatch"),
            ("--clip-coef", Number(float, "(0, 10]"), 0.2, "PPO surrogate clipping"),
            ("--clip-vloss", SWITCH, True, "clip the value loss as PPO does"),
            ("--ent-coef", COEFFICIENT, 0.01, "entropy bonus coefficient"),
            ("--vf-coef", COEFFICIENT, 0.5, "value loss coefficient"),
            ("--max-grad-norm", POSITIVE, 0.5, "gradient clipping norm"),
            ("--target-kl", POSITIVE, None, "stop the epochs early past this approximate KL"),
            ("--aug", str, "cutout_color", f"bae/rad/drac's augmentation: {', '.join(augmentations.names(AUG_KIND))}"),
            *augmentation_flags(AUG_KIND, METHOD_AUG_DEFAULTS),
            ("--bae-num-augs", Number(int, "[1, 64]"), 1, "BAE: augmented copies M of the rollout (paper: 1)"),
            (
                "--bae-value-target",
                ("mean", "clean", "original"),
                "mean",
                "BAE value target: mean = A_BAE + mean_i V_i, clean = A_BAE + V_0, "
                "original = A_GAE + mean_i V_i (the authors' code)",
            ),
            ("--drac-coef", COEFFICIENT, 0.1, "DrAC: weight of the policy and value regularisers"),
            ("--bae-chunk", COUNT, None, "BAE: images per value pass (default: 2048 on CUDA, 128 on a CPU)"),
            ("--update-chunk", COUNT, None, "images per update pass (default: the minibatch on CUDA, 512 on a CPU)"),
            ("--num-eval-envs", MANY, 64, "test environments on the full level distribution"),
            ("--eval-every", COUNT, 4, "evaluate on the test environments every N updates"),
            ("--eval-steps", COUNT, 256, "steps per test environment per evaluation"),
            ("--eval-greedy", SWITCH, False, "test with the argmax action (scripts/evaluate.py's --greedy)"),
            ("--bf16", SWITCH, None, "bfloat16 autocast (default: where the CPU or GPU has it natively)"),
            ("--cuda", SWITCH, True, "use CUDA when available"),
            ("--torch-deterministic", SWITCH, True, "torch.backends.cudnn.deterministic"),
            ("--num-threads", THREADS, None, "torch CPU threads (default: torch's choice)"),
            ("--checkpoint-every", NON_NEGATIVE_INT, 25, "checkpoint every N updates (0: only on stop and at the end)"),
            *RUN_FLAGS,
        ]
    )


def chunk_sizes(args, device):
    """(--bae-chunk, --update-chunk) by device: large on CUDA, small on a CPU (scripts/bench_value_pass.py)."""
    on_cuda = device.type == "cuda"
    return args.bae_chunk or (2048 if on_cuda else 128), args.update_chunk or (args.minibatch_size if on_cuda else 512)


def parse_args(argv=None):
    p = build_parser()
    args = p.parse_args(argv)
    if args.track and importlib.util.find_spec("wandb") is None:
        p.error("--track needs Weights & Biases, which is not installed: pip install wandb")
    if args.track and not wandb_can_log():
        p.error("--track needs a W&B login (wandb login, or WANDB_API_KEY) or offline logging (WANDB_MODE=offline)")
    check_args(p, args, argv)
    rollout_bytes = (args.num_steps + 1) * args.num_envs * 64 * 64 * 3  # the rollout's uint8 images
    if rollout_bytes > os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") // 2:
        p.error(
            f"a rollout of {args.num_envs} x {args.num_steps} images ({rollout_bytes / 2**30:.0f} GiB) "
            "does not fit in half this machine's memory"
        )
    return args


# Agent: IMPALA CNN (Espeholt et al., 2018), as in the Procgen paper.


def layer_init(layer, std=np.sqrt(2), bias_const=0.0):
    nn.init.orthogonal_(layer.weight, std)
    nn.init.constant_(layer.bias, bias_const)
    return layer


class ResidualBlock(nn.Module):
    def __init__(self, channels):
        super().__init__()
        self.conv0 = nn.Conv2d(channels, channels, kernel_size=3, padding=1)
        self.conv1 = nn.Conv2d(channels, channels, kernel_size=3, padding=1)

    def forward(self, x):  # x + conv1(relu(conv0(relu(x)))); in place where autograd allows, the same numbers
        return self.conv1(torch.relu_(self.conv0(torch.relu(x)))).add_(x)


class ConvSequence(nn.Module):
    """conv 3x3, max-pool 3x3 stride 2, two residual blocks: halves height and width."""

    def __init__(self, in_channels, out_channels):
        super().__init__()
        self.conv = nn.Conv2d(in_channels, out_channels, kernel_size=3, padding=1)
        self.pool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        self.res0 = ResidualBlock(out_channels)
        self.res1 = ResidualBlock(out_channels)

    def forward(self, x):
        return self.res1(self.res0(self.pool(self.conv(x))))


class Agent(nn.Module):
    """IMPALA CNN (channels 16, 32, 32; 256 hidden units) with policy and value heads."""

    def __init__(self, num_actions, channels=(16, 32, 32)):
        super().__init__()
        layers, in_channels = [], 3
        for out_channels in channels:
            layers.append(ConvSequence(in_channels, out_channels))
            in_channels = out_channels
        side = 64 // 2 ** len(channels)
        self.network = nn.Sequential(
            *layers,
            nn.Flatten(),
            nn.ReLU(inplace=True),
            nn.Linear(in_channels * side * side, 256),
            nn.ReLU(inplace=True),
        )
        self.actor = layer_init(nn.Linear(256, num_actions), std=0.01)
        self.critic = layer_init(nn.Linear(256, 1), std=1.0)

    def forward(self, images):
        """uint8 images [B, 64, 64, 3] -> (logits [B, A], values [B]), both float32. The NHWC images are
        viewed as NCHW, which is channels_last memory."""
        hidden = self.network(images.permute(0, 3, 1, 2).float() / 255.0)
        return self.actor(hidden).float(), self.critic(hidden).squeeze(-1).float()


# Rollout and advantages


def rollout_value_sets(agent, obs, values, next_value, args, augment, aug_generator, autocast):
    """Values [M+1, T+1, N] of obs [T+1, N, 64, 64, 3]: the rollout's own, then for BAE those of M augmented copies."""
    clean_values = torch.cat((values, next_value[None]))[None]  # [1, T+1, N]
    if args.method != "bae":
        return clean_values
    # [method] BAE, Algorithm 1, line 9: M augmented copies of every observation of the rollout, valued in
    # chunks of --bae-chunk images. Used nowhere else.
    clean = obs.reshape(-1, 64, 64, 3)  # [(T+1) N, 64, 64, 3], a view
    aug_values = torch.zeros((args.bae_num_augs, clean.shape[0]), device=obs.device)
    for m in range(args.bae_num_augs):
        for start in range(0, clean.shape[0], args.bae_chunk):
            chunk = augment(clean[start : start + args.bae_chunk], aug_generator)
            with autocast():
                aug_values[m, start : start + args.bae_chunk] = agent(chunk)[1]
    return torch.cat((clean_values, aug_values.reshape(args.bae_num_augs, *obs.shape[:2])))


# PPO update


def ppo_loss(agent, mb, args, augment, aug_generator, autocast):
    """CleanRL's PPO loss on a chunk of a minibatch, a dict of [B, ...] tensors with its advantages already
    normalised over the whole minibatch, plus DrAC's regularisers."""
    with autocast():
        logits, newvalue = agent(mb["obs"])
    dist = Categorical(logits=logits)
    newlogprob = dist.log_prob(mb["actions"])
    entropy = dist.entropy()
    logratio = newlogprob - mb["logprobs"]
    ratio = logratio.exp()

    pg_loss1 = -mb["advantages"] * ratio
    pg_loss2 = -mb["advantages"] * torch.clamp(ratio, 1 - args.clip_coef, 1 + args.clip_coef)
    pg_loss = torch.max(pg_loss1, pg_loss2).mean()

    if args.clip_vloss:
        v_loss_unclipped = (newvalue - mb["returns"]) ** 2
        v_clipped = mb["values"] + torch.clamp(newvalue - mb["values"], -args.clip_coef, args.clip_coef)
        v_loss_clipped = (v_clipped - mb["returns"]) ** 2
        v_loss = 0.5 * torch.max(v_loss_unclipped, v_loss_clipped).mean()
    else:
        v_loss = 0.5 * ((newvalue - mb["returns"]) ** 2).mean()

    entropy_loss = entropy.mean()
    loss = pg_loss - args.ent_coef * entropy_loss + v_loss * args.vf_coef
    stats = {"policy_loss": pg_loss, "value_loss": v_loss, "entropy": entropy_loss}

    if args.method == "drac":  # [method] DrAC's regulariser
        # G_pi = -log pi(a'|f(s)), a' ~ pi(.|s); G_V = 0.5 (V(f(s)) - sg V(s))^2. The clean pass is the PPO loss's.
        with autocast():
            aug_logits, aug_value = agent(augment(mb["obs"], aug_generator))
        stats["drac_policy_reg"] = -Categorical(logits=aug_logits).log_prob(dist.sample()).mean()
        stats["drac_value_reg"] = 0.5 * ((aug_value - newvalue.detach()) ** 2).mean()
        loss = loss + args.drac_coef * (stats["drac_policy_reg"] + stats["drac_value_reg"])

    with torch.no_grad():
        stats["old_approx_kl"] = (-logratio).mean()
        stats["approx_kl"] = ((ratio - 1) - logratio).mean()
        stats["clipfrac"] = ((ratio - 1.0).abs() > args.clip_coef).float().mean()
    stats["loss"] = loss
    return loss, stats


def minibatch_step(agent, optimizer, batch, mb_inds, args, augment, aug_generator, autocast):
    """One gradient step on batch's minibatch mb_inds: PPO loss, gradients clipped to max_grad_norm, Adam."""
    mb_advantages = batch["advantages"][mb_inds]
    if args.norm_adv:  # over the whole minibatch, whatever --update-chunk
        mb_advantages = (mb_advantages - mb_advantages.mean()) / (mb_advantages.std() + 1e-8)
    optimizer.zero_grad()
    stats = {}
    for chunk in range(0, args.minibatch_size, args.update_chunk):
        inds = mb_inds[chunk : chunk + args.update_chunk]
        mb = {name: batch[name][inds] for name in ("obs", "actions", "logprobs", "returns", "values")}
        mb["advantages"] = mb_advantages[chunk : chunk + args.update_chunk]
        if args.method == "rad":  # [method] RAD trains on augmented observations
            mb["obs"] = augment(mb["obs"], aug_generator)
        loss, chunk_stats = ppo_loss(agent, mb, args, augment, aug_generator, autocast)
        share = len(inds) / args.minibatch_size
        (loss * share).backward()
        for name, value in chunk_stats.items():
            stats[name] = stats.get(name, 0) + value.detach() * share
    nn.utils.clip_grad_norm_(agent.parameters(), args.max_grad_norm, foreach=True)
    optimizer.step()
    return stats


def main(argv=None):
    args = parse_args(argv)
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    if args.num_threads is not None:
        torch.set_num_threads(args.num_threads)
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")
    args.bae_chunk, args.update_chunk = chunk_sizes(args, device)
    native = native_bf16(device)
    args.bf16 = native if args.bf16 is None else args.bf16  # each machine's fastest precision, unless told
    if device.type == "cpu":
        keep_freed_memory()
    autocast = lambda: torch.autocast(device.type, dtype=torch.bfloat16, enabled=args.bf16)  # noqa: E731
    if args.bf16 and device.type == "cpu" and not cpu_has_native_bf16():
        print(
            "warning: --bf16 on a CPU without native bfloat16 (no AVX-512 BF16 or AMX): it is emulated and "
            "float32 is faster here (scripts/bench_procgen.py measures both)",
            file=sys.stderr,
        )
    aug_generator = torch.Generator(device=device).manual_seed(args.seed)
    augment = augmentations.make(args.aug, AUG_KIND, **augmentation_params(args))
    checkpoint, run_path = run_folder(args)
    vars(args).update(provenance(device))  # logged: one code version per comparison, and any change of CPU shown
    if args.total_timesteps % args.batch_size:
        steps = args.num_iterations * args.batch_size
        print(f"--total-timesteps {args.total_timesteps} is not a whole number of rollouts: {steps} steps will run")

    if checkpoint is not None and "episodes" not in checkpoint:
        usage_error(
            f"the checkpoint of update {checkpoint['iteration']} holds no environment states (written by commit "
            f"{checkpoint['args'].get('git_commit')}, before they were saved): resume it with that commit's code"
        )
    stop = catch_stop_signals()  # from here on, start-up included, a stop ends the run at a checkpoint
    print(f"precision: {'bf16' if args.bf16 else 'float32'} ({device.type}, native bf16: {native})")
    envs = make_train_envs(args, args.seed)  # a resumed run puts its saved episodes back (restore_episodes)
    test_envs = make_test_envs(args, args.seed + TEST_SEED_OFFSET)
    if args.capture_video:
        make_render_env(args, args.seed).close()  # before training: one error line if videos cannot be made
    agent = Agent(envs.single_action_space.n).to(device, memory_format=torch.channels_last)
    optimizer = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5, fused=True)

    T, N = args.num_steps, args.num_envs
    # uint8, scaled inside the model; slot T holds the observation after the rollout.
    obs = torch.zeros((T + 1, N, 64, 64, 3), dtype=torch.uint8, device=device)
    actions = torch.zeros((T, N), dtype=torch.long, device=device)
    logprobs, values = torch.zeros((T, N), device=device), torch.zeros((T, N), device=device)
    # Copied to the device once per rollout.
    rewards_host, dones_host = np.zeros((T, N), dtype=np.float32), np.zeros((T, N), dtype=np.float32)
    recent_returns = deque(maxlen=RETURN_WINDOW)
    normalizer = next(w for w in vector_wrappers(envs) if isinstance(w, gym.wrappers.vector.NormalizeReward))
    stateful = {"agent": agent, "optimizer": optimizer, "return_rms": normalizer.return_rms}
    stateful["recent_returns"] = recent_returns
    generators = {"aug": aug_generator}

    first_iteration, global_step = 1, 0
    if checkpoint is not None:
        first_iteration, global_step = restore_state(checkpoint, stateful, generators, run_path, args)
    run = RunOutputs(args, run_path, checkpoint, stop)
    start_time, start_step = time.time(), global_step
    next_obs, next_done_host, test_obs = restore_episodes(checkpoint, envs, test_envs, device)

    try:
        for iteration in range(first_iteration, args.num_iterations + 1):
            lr = args.learning_rate * (1.0 - (iteration - 1.0) / args.num_iterations if args.anneal_lr else 1.0)
            optimizer.param_groups[0]["lr"] = lr

            with torch.inference_mode():
                # Rollout: only observations and actions cross between host and device per step.
                for step in range(T):
                    global_step += N
                    obs[step] = next_obs
                    dones_host[step] = next_done_host
                    with autocast():
                        logits, value = agent(next_obs)
                    dist = Categorical(logits=logits)
                    action = dist.sample()
                    actions[step] = action
                    logprobs[step] = dist.log_prob(action)
                    values[step] = value
                    next_obs_np, reward, terminations, truncations, infos = envs.step(action.cpu().numpy())
                    next_obs = torch.as_tensor(next_obs_np, device=device)
                    rewards_host[step] = reward
                    next_done_host = np.logical_or(terminations, truncations).astype(np.float32)
                    log_episodes(run.writer, infos, global_step, recent_returns)

                obs[T] = next_obs
                rewards, dones, next_done = (
                    torch.as_tensor(x, device=device) for x in (rewards_host, dones_host, next_done_host)
                )
                with autocast():
                    next_value = agent(next_obs)[1]
                value_sets = rollout_value_sets(agent, obs, values, next_value, args, augment, aug_generator, autocast)
                # [method] BAE: Eq. 3-5 over the M+1 value sets (GAE: the clean one alone)
                advantages, returns = advantages_and_targets(
                    rewards, value_sets, dones, next_done, args.gamma, args.gae_lambda, args.bae_value_target
                )
                bae_stats = {}  # [method] BAE: how far its copies move its values and advantages from GAE's
                if args.method == "bae":
                    bae_stats = bae_diagnostics(rewards, value_sets, dones, next_done, args.gamma, args.gae_lambda)

            batch = {
                "obs": obs[:T].reshape(-1, 64, 64, 3),
                "actions": actions.reshape(-1),
                "logprobs": logprobs.reshape(-1),
                "advantages": advantages.reshape(-1),
                "returns": returns.reshape(-1),
                "values": values.reshape(-1),
            }

            # PPO update
            minibatch_stats = []
            for epoch in range(args.update_epochs):
                b_inds = torch.randperm(args.batch_size, device=device)
                for start in range(0, args.batch_size, args.minibatch_size):
                    mb_inds = b_inds[start : start + args.minibatch_size]
                    stats = minibatch_step(agent, optimizer, batch, mb_inds, args, augment, aug_generator, autocast)
                    minibatch_stats.append(stats)
                if args.target_kl is not None and stats["approx_kl"] > args.target_kl:
                    break
            check_finite(minibatch_stats, agent, iteration, run.last_checkpoint)

            # Generalisation: the test levels, every --eval-every updates and after the last. The checkpoint keeps
            # the test episodes from before that extra evaluation: a run continued past it plays on as a longer run.
            scheduled = iteration % args.eval_every == 0
            test_episodes = env_state(test_envs) if iteration == args.num_iterations and not scheduled else None
            if scheduled or iteration == args.num_iterations:
                test_obs = evaluate_test_levels(agent, test_envs, test_obs, args, run.writer, global_step, autocast)

            sps = int((global_step - start_step) / (time.time() - start_time))
            scalars = update_scalars(lr, sps, minibatch_stats, value_sets[0, :-1], returns, bae_stats)
            scalars["charts/bf16"] = float(args.bf16)  # the precision of this update (a resume may change it)
            video = lambda: video_episode(agent, args, iteration, autocast)  # noqa: E731

            def state():  # a checkpoint's: the training state and the episodes in progress
                games = {
                    "train": env_state(envs),
                    "test": test_episodes or env_state(test_envs),
                    "done": next_done_host,
                }
                return checkpoint_state(args, iteration, global_step, stateful, generators) | {"episodes": games}

            if run.end_update(iteration, global_step, scalars, recent_returns, video, state):
                break
    finally:
        envs.close()
        test_envs.close()
        run.close()
    run.finish({"args": vars(args), "agent": agent.state_dict()})


# Environments and the test levels


def procgen_games(num, args, num_levels, start_level, seed, **kwargs):
    """num games of --env-id and --distribution-mode in procgen's own gym3 vector env."""
    with contextlib.redirect_stderr(io.StringIO()):  # procgen imports old gym, which prints a notice
        from procgen import ProcgenGym3Env
    where = {"num_levels": num_levels, "start_level": start_level, "distribution_mode": args.distribution_mode}
    return ProcgenGym3Env(num=num, env_name=args.env_id, rand_seed=seed, **where, **kwargs)


class ProcgenVectorEnv(gym.vector.VectorEnv):
    """procgen's games behind gymnasium's VectorEnv API. Procgen resets a finished episode itself (SAME_STEP
    autoreset, no final_obs); it cannot be reset or reseeded once built: reset() returns the current frames."""

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}

    def __init__(self, num_envs, args, num_levels, start_level, seed):
        self.env = procgen_games(num_envs, args, num_levels, start_level, seed)
        self.num_envs = num_envs
        self.single_observation_space = gym.spaces.Box(0, 255, (64, 64, 3), np.uint8)
        self.single_action_space = gym.spaces.Discrete(15)
        self.observation_space = gym.vector.utils.batch_space(self.single_observation_space, num_envs)
        self.action_space = gym.vector.utils.batch_space(self.single_action_space, num_envs)

    def _info(self):
        return {"level_seed": np.array([info["level_seed"] for info in self.env.get_info()])}

    def reset(self, *, seed=None, options=None):
        _, obs, _ = self.env.observe()
        return obs["rgb"], self._info()

    def step(self, actions):
        self.env.act(np.asarray(actions, dtype=np.int32))
        reward, obs, first = self.env.observe()
        truncated = np.zeros(self.num_envs, dtype=bool)  # procgen's time limits end episodes as terminations
        return obs["rgb"], reward, first, truncated, self._info()

    def close(self):
        self.env = None


def make_train_envs(args, seed):
    envs = ProcgenVectorEnv(args.num_envs, args, args.num_levels, args.start_level, seed)
    envs = gym.wrappers.vector.RecordEpisodeStatistics(envs)  # raw returns, before normalisation
    envs = gym.wrappers.vector.NormalizeReward(envs, gamma=args.gamma)
    return gym.wrappers.vector.ClipReward(envs, -10, 10)


def make_test_envs(args, seed):
    """The full level distribution of the same mode; no reward normalisation."""
    envs = ProcgenVectorEnv(args.num_eval_envs, args, 0, 0, seed)
    return gym.wrappers.vector.RecordEpisodeStatistics(envs)


def evaluate_test_levels(agent, test_envs, test_obs, args, writer, global_step, autocast):
    """--eval-steps steps of the test levels, episodes carried over, logged as charts/test_*; the next observations.
    A generator of its own: how often the test levels are played changes nothing in training."""
    generator = torch.Generator(device=test_obs.device).manual_seed(args.seed * 100_003 + global_step)
    with torch.inference_mode():
        for _ in range(args.eval_steps):
            with autocast():
                logits = agent(test_obs)[0]
            if args.eval_greedy:
                action = logits.argmax(-1)
            else:
                action = torch.multinomial(torch.softmax(logits.float(), -1), 1, generator=generator)[:, 0]
            test_obs_np, _, _, _, infos = test_envs.step(action.cpu().numpy())
            test_obs = torch.as_tensor(test_obs_np, device=test_obs.device)
            log_episodes(writer, infos, global_step, prefix="charts/test_")
    return test_obs


def keep_freed_memory():
    """Freed memory kept in the heap: glibc unmaps each freed block over 32 MB, so the CNN's activations were paged
    in anew (1 GB of page faults per 512 images); kept, its pass runs 1.4x faster on a CPU, the same numbers."""
    if platform.libc_ver()[0] == "glibc":
        libc = ctypes.CDLL(None)
        libc.mallopt(-4, 0)  # M_MMAP_MAX: no block of its own mapping, so no block is unmapped when freed
        libc.mallopt(-1, 2**31 - 1)  # M_TRIM_THRESHOLD: keep the heap's free top (up to 2 GiB)


def cpu_has_native_bf16():
    """Whether oneDNN runs bfloat16 natively on this CPU (AVX-512 BF16 or AMX); elsewhere it is emulated."""
    return torch.ops.mkldnn._is_mkldnn_bf16_supported()


def native_bf16(device):
    """Whether device runs bfloat16 natively: a GPU from Ampere on, a CPU with AVX-512 BF16 or AMX."""
    return torch.cuda.is_bf16_supported() if device.type == "cuda" else cpu_has_native_bf16()


# The wrappers' state of the episodes in progress (gymnasium 1.x): RecordEpisodeStatistics' returns and lengths so
# far, NormalizeReward's discounted returns; its running variance is the checkpoint's return_rms.
EPISODE_ATTRIBUTES = ("episode_returns", "episode_lengths", "prev_dones", "episode_count", "accumulated_reward")


def vector_wrappers(envs):
    """The wrappers of a wrapped vector environment, outermost first."""
    while isinstance(envs, gym.vector.VectorWrapper):
        yield envs
        envs = envs.env


def env_state(envs):
    """The episodes in progress: each game's procgen state and the wrappers' EPISODE_ATTRIBUTES."""
    state = {
        type(wrapper).__name__: {a: np.copy(getattr(wrapper, a)) for a in EPISODE_ATTRIBUTES if hasattr(wrapper, a)}
        for wrapper in vector_wrappers(envs)
    }
    return state | {"games": envs.unwrapped.env.callmethod("get_state")}


def restore_episodes(checkpoint, envs, test_envs, device):
    """(observations, done flags, test observations): the new environments', or the checkpoint's episodes put back."""
    saved, observations = checkpoint["episodes"] if checkpoint else {}, []
    for name, vector_env in (("train", envs), ("test", test_envs)):
        if saved:
            vector_env.unwrapped.env.callmethod("set_state", saved[name]["games"])
        observations.append(torch.as_tensor(vector_env.reset()[0], device=device))  # the games' current frames
        for wrapper in vector_wrappers(vector_env) if saved else ():  # after reset(), which zeroes them
            for attribute, value in saved[name][type(wrapper).__name__].items():
                setattr(wrapper, attribute, np.copy(value))
    done = np.copy(saved["done"]) if saved else np.zeros(envs.num_envs, np.float32)
    return observations[0], done, observations[1]


class ProcgenRenderEnv(gym.Env):
    """One Procgen env with 512x512 rgb_array frames for videos; one per episode (procgen cannot reset)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 15}

    def __init__(self, args, seed):
        self.env = procgen_games(1, args, args.num_levels, args.start_level, seed, render_mode="rgb_array")
        self.observation_space = gym.spaces.Box(0, 255, (64, 64, 3), np.uint8)
        self.action_space = gym.spaces.Discrete(15)

    def reset(self, *, seed=None, options=None):
        return self.env.observe()[1]["rgb"][0], {}

    def step(self, action):
        self.env.act(np.array([action], dtype=np.int32))
        reward, obs, first = self.env.observe()
        return obs["rgb"][0], float(reward[0]), bool(first[0]), False, {}

    def render(self):
        return self.env.get_info()[0]["rgb"]

    def close(self):
        self.env = None


def make_render_env(args, seed):
    """A ProcgenRenderEnv, with one error line if it cannot render or no video writer is installed."""
    try:
        with warnings.catch_warnings():  # imageio-ffmpeg 0.3 imports pkg_resources
            warnings.simplefilter("ignore")
            import imageio_ffmpeg
        imageio_ffmpeg.get_ffmpeg_exe()
        env = ProcgenRenderEnv(args, seed)
        if np.asarray(env.render()).ndim != 3:
            raise RuntimeError("procgen renders no rgb_array frames")
    except Exception as e:
        usage_error(f"--capture-video: cannot render {args.env_id} to video ({type(e).__name__}: {e})".splitlines()[0])
    return env


def video_episode(agent, args, iteration, autocast):
    """(env, policy) of a video: a new render environment, the policy sampled by a generator of its own."""
    generator = torch.Generator().manual_seed(args.seed * 100_003 + iteration)
    device = next(agent.parameters()).device

    def policy(obs):
        with torch.inference_mode(), autocast():
            logits = agent(torch.as_tensor(obs, device=device)[None])[0]
        return torch.multinomial(torch.softmax(logits.float().cpu(), -1), 1, generator=generator).item()

    return ProcgenRenderEnv(args, args.seed + iteration), policy


# The plumbing: flags, run folders, checkpoints, logging. The same, to the character, in both scripts
# (tests/test_twins.py).


class OneLineErrorParser(argparse.ArgumentParser):
    """Bad input: one error line on stderr and exit status 2; a misspelt or shortened flag is told the nearest
    ones (no abbreviations); every negative number, 1e-3's form included, is read as a value."""

    NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")

    def __init__(self, *args, **kwargs):
        super().__init__(*args, allow_abbrev=False, **kwargs)
        self._negative_number_matcher = self.NEGATIVE_NUMBER  # argparse's own misses exponents

    def error(self, message):
        if message.startswith("argument --env-id: invalid choice:"):  # the Procgen games' choice
            message += "; for a gymnasium or PyBullet environment, use ppo_continuous_bae.py"
        if message.startswith("unrecognized arguments: "):
            typed = next((word.split("=")[0] for word in message.split()[2:] if word.startswith("--")), "")
            flags = [s for a in self._actions for s in a.option_strings]
            close = difflib.get_close_matches(typed, flags, n=3, cutoff=0.7)
            message += f"; did you mean {' or '.join(close)}?" if close else ""
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


class Number:
    """An argparse type: an int or a float in an interval such as "[1, 1000]" or "(0, inf)", never nan or infinite."""

    def __init__(self, kind, interval):
        self.kind, self.interval = kind, interval
        self.low, self.high = (float(bound) for bound in interval[1:-1].split(","))

    def __call__(self, text):
        try:
            value = self.kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected {'an integer' if self.kind is int else 'a number'}, got {text!r}"
            )
        above = value >= self.low if self.interval[0] == "[" else value > self.low
        below = value <= self.high if self.interval[-1] == "]" else value < self.high
        if not (above and below and abs(value) < float("inf")):
            raise argparse.ArgumentTypeError(f"must be in {self.interval}, got {text}")
        return value


SWITCH = argparse.BooleanOptionalAction
# Every integer flag ends where the machine can still run it, so that no value accepted here overflows later.
COUNT, NON_NEGATIVE_INT = Number(int, "[1, 1000000]"), Number(int, "[0, 1000000]")
MANY, THREADS = Number(int, "[1, 4096]"), Number(int, "[1, 1024]")  # environments; torch threads
TIMESTEPS, POSITIVE = Number(int, "[1, 1000000000000]"), Number(float, "(0, 1000000]")
COEFFICIENT = Number(float, "[0, 1000]")  # a loss term's weight
MAX_BATCH = 2**22  # steps per rollout, num-envs x num-steps
# Where a run writes and what it records: (flag, type, default, help) as in build_parser
RUN_FLAGS = [
    ("--exp-name", str, os.path.basename(__file__)[: -len(".py")], "experiment name"),
    ("--run-dir", str, "runs", "TensorBoard logs go to <run-dir>/<run name>"),
    ("--run-name", str, None, "run folder name (default: <env>__<exp-name>__<method>__<seed>__<unix time>)"),
    ("--resume", str, None, "a checkpoint path, or 'auto': the newest valid checkpoint of the same arguments"),
    ("--replace-run", SWITCH, False, "a fresh start into a used run folder moves the old run aside first"),
    ("--save-model", SWITCH, False, "write the final model to <run>/model.pt (for scripts/evaluate.py)"),
    ("--capture-video", SWITCH, False, "record an episode to <run>/videos/ after update 1, every N and the last"),
    ("--video-every", COUNT, 200, "updates between videos (--capture-video)"),
    ("--video-max-steps", COUNT, None, "end a recorded episode after this many steps (default: the whole episode)"),
    ("--track", SWITCH, False, "also log to Weights & Biases (WANDB_MODE=offline: a local run)"),
    ("--wandb-project-name", str, "bae-ppo", "Weights & Biases project (--track)"),
    ("--wandb-entity", str, None, "Weights & Biases team or user (--track)"),
]
# Flags that only some runs use: given to another, they would do nothing, and are refused.
METHOD_FLAGS = {"bae": ("bae_num_augs", "bae_value_target", "bae_chunk"), "drac": ("drac_coef",)}
VIDEO_FLAGS = ("video_every", "video_max_steps")


def wandb_can_log():
    """Whether W&B can log without asking: offline or disabled, or a key (environment or ~/.netrc) to log in."""
    if os.environ.get("WANDB_MODE") in ("offline", "disabled", "dryrun") or os.environ.get("WANDB_API_KEY"):
        return True
    with contextlib.suppress(OSError, netrc.NetrcParseError):
        return netrc.netrc().authenticators("api.wandb.ai") is not None
    return False


def usage_error(message):
    """Bad input found after parsing (an unknown environment, a checkpoint): the parser's error line. A run
    folder this run made and has not logged into yet is removed first: a refused run leaves nothing."""
    for path in list(UNLOGGED_RUN_FOLDERS):
        UNLOGGED_RUN_FOLDERS.discard(path)
        with contextlib.suppress(OSError):
            os.rmdir(path)  # only where still empty
        unlock_run_folder(path)
    OneLineErrorParser(prog=PROG).error(message)


def flag_parser(flags):
    """The parser of a table of (flag, type: a Number, SWITCH, str or a tuple of choices, default, help)."""
    p = OneLineErrorParser(prog=PROG, description=__doc__.splitlines()[0])
    for flag, kind, default, text in flags:  # a flag whose default is None says its own in its help
        how = {"action": SWITCH} if kind is SWITCH else {"choices": kind} if isinstance(kind, tuple) else {"type": kind}
        p.add_argument(flag, default=default, help=text if default is None else f"{text} (default: %(default)s)", **how)
    return p


def flag_of(dest):
    """The flag of an argument: --num-envs for num_envs."""
    return f"--{dest.replace('_', '-')}"


def augmentation_flags(kind, method_defaults):
    """(flag, type, default, help) of each --aug-<parameter>, unset until check_args fills in --aug's."""
    flags = []
    for param, by_aug in augmentations.by_parameter(kind).items():
        example, (low, high) = next(iter(by_aug.values())), augmentations.INTERVALS.get(param, (0, 1000))
        text = ", ".join(f"{default} for {name}" for name, default in by_aug.items())
        text += "".join(f"; {method}: {own[param]}" for method, own in method_defaults.items() if param in own)
        kind_of = SWITCH if isinstance(example, bool) else Number(type(example), f"[{low}, {high}]")
        flags.append((flag_of(f"aug_{param}"), kind_of, None, f"--aug's {param} (default: {text})"))
    return flags


def check_args(p, args, argv):
    """The sizes the flags derive; one error line for sizes that do not fit, an idle flag or bad --aug parameters."""
    args.batch_size = args.num_envs * args.num_steps
    if args.batch_size % args.num_minibatches:
        p.error(f"--num-minibatches {args.num_minibatches} does not divide the batch ({args.batch_size} steps)")
    if args.total_timesteps < args.batch_size:
        p.error(f"--total-timesteps {args.total_timesteps} is less than one rollout ({args.batch_size} steps)")
    if args.batch_size > MAX_BATCH:
        p.error(f"a rollout of num-envs x num-steps = {args.batch_size} steps is more than {MAX_BATCH} can hold")
    args.minibatch_size = args.batch_size // args.num_minibatches
    args.num_iterations = args.total_timesteps // args.batch_size
    end = int(Number(int, SEED_RANGE).high)  # the seeds derived from --seed: + env index, + update, the test's
    if args.seed + args.num_envs + args.num_iterations + TEST_SEED_OFFSET >= end:
        p.error(f"--seed {args.seed}: the seeds the run derives from it (seed + envs + updates) reach {end}")
    bare = build_parser()  # parses the flags given in argv, and no defaults
    for action in bare._actions:
        action.default = argparse.SUPPRESS
    given = vars(bare.parse_args(argv))
    for method, names in METHOD_FLAGS.items():
        for name in (n for n in names if n in given and args.method != method):
            p.error(f"{flag_of(name)} is for --method {method}: it does nothing with --method {args.method}")
    for name in (n for n in given if args.method == "gae" and (n == "aug" or n.startswith("aug_"))):
        p.error(f"{flag_of(name)} does nothing with --method gae, which uses no augmentation")
    for name in (n for n in VIDEO_FLAGS if n in given and not args.capture_video):
        p.error(f"{flag_of(name)} does nothing without --capture-video")
    aug_given = {param: getattr(args, f"aug_{param}") for param in augmentations.by_parameter(AUG_KIND)}
    label = lambda param: flag_of(f"aug_{param}")  # noqa: E731
    try:
        params = augmentations.resolve(args.aug, AUG_KIND, aug_given, METHOD_AUG_DEFAULTS.get(args.method, {}), label)
    except ValueError as e:
        p.error(str(e))
    vars(args).update({f"aug_{param}": value for param, value in params.items()})


def augmentation_params(args):
    """--aug's parameters, from their flags."""
    return {param: getattr(args, f"aug_{param}") for param in augmentations.parameters(args.aug)}


# What may change when a run is resumed (where it writes, what it records, how fast the same update runs, the
# platform, the sizes that follow from the flags compared) besides each script's own; every other argument must match.
RESUMABLE_CHANGES = OWN_RESUMABLE | set(
    "resume replace_run run_name run_dir checkpoint_every save_model cuda num_threads git_commit track "
    "wandb_project_name wandb_entity capture_video video_every video_max_steps cpu cpu_capability native_bf16 device "
    "batch_size minibatch_size num_iterations".split()
)
# Besides tensors and plain containers, checkpoints and models hold numpy arrays and scalars (normalisation
# statistics, numpy's RNG state). Loading allows these types and nothing else: a file that would run code is refused.
NUMPY_TYPES = [
    np.core.multiarray._reconstruct,
    np.core.multiarray.scalar,
    np.ndarray,
    np.dtype,
    *(type(np.dtype(t)) for t in (np.float64, np.float32, np.uint32, np.int64, np.bool_)),
]
RUN_FILES = ("events.out.tfevents.*", "checkpoints/update_*.pt", "model.pt")  # what makes a folder a run's


class CheckpointError(Exception):
    pass


def provenance(device):
    """What a run (or its resumed part) ran: the commit of this file's checkout ('-dirty' if tracked files changed,
    None outside git), the CPU, the instruction set torch dispatches to, native bf16, the device."""
    git = ["git", "-C", os.path.dirname(os.path.abspath(__file__))]
    try:
        head, changed = (
            subprocess.run(git + command, capture_output=True, text=True, check=True).stdout.strip()
            for command in (["rev-parse", "HEAD"], ["status", "--porcelain", "--untracked-files=no"])
        )
        commit = head + ("-dirty" if changed else "")
    except (OSError, subprocess.CalledProcessError):
        commit = None
    cpu = None
    with contextlib.suppress(OSError), open("/proc/cpuinfo") as f:
        cpu = next((line.split(":", 1)[1].strip() for line in f if line.startswith("model name")), None)
    return {
        "git_commit": commit,
        "cpu": cpu or platform.processor() or platform.machine(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "native_bf16": torch.ops.mkldnn._is_mkldnn_bf16_supported(),
        "device": str(device),
    }


def save_atomically(obj, path, on_failure=""):
    """torch.save to a temporary file, then renamed; a failed write exits with one line ending with on_failure."""
    data = io.BytesIO()
    torch.save(obj, data)  # in memory first: torch's file writer reports a full disk as an iostream error
    try:
        with open(f"{path}.tmp", "wb") as f:
            f.write(data.getbuffer())
        os.replace(f"{path}.tmp", path)
    except OSError as e:
        with contextlib.suppress(OSError):
            os.remove(f"{path}.tmp")
        raise SystemExit(f"{PROG}: error: could not write {path}: {e.strerror}{on_failure}") from None


def load_checkpoint(path):
    """A checkpoint or model, loaded without running code (weights_only); CheckpointError says what a bad one is."""
    if os.path.isdir(path):
        raise CheckpointError(f"{path} is a folder: pass a file in it, such as <run>/checkpoints/update_<N>.pt")
    if not os.path.exists(path):
        raise CheckpointError(f"{path}: no such file")
    try:  # torch's zip format checks no CRC when it loads: a flipped byte would load as a changed weight
        with zipfile.ZipFile(path) as archive:
            damaged = archive.testzip()
    except (zipfile.BadZipFile, OSError):
        damaged = None  # not a zip: torch's legacy format, or no checkpoint at all (below)
    if damaged:
        raise CheckpointError(f"checkpoint {path} is corrupt (CRC check failed: {damaged})")
    try:
        with torch.serialization.safe_globals(NUMPY_TYPES), warnings.catch_warnings():
            warnings.simplefilter("ignore")  # torch's warnings about a refused file: the line below says it
            saved = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:
        unsafe = re.search(r"unsupported global:? (?:GLOBAL )?(\S+)", str(e), re.IGNORECASE)  # torch names it
        if unsafe:
            raise CheckpointError(
                f"{path} holds {unsafe[1]}, not only tensors, numpy arrays and plain containers: "
                "refused, loading it could run code"
            ) from None
        raise CheckpointError(f"checkpoint {path} is truncated or corrupt ({type(e).__name__})") from None
    if not isinstance(saved, dict) or not isinstance(saved.get("args"), dict) or "agent" not in saved:
        raise CheckpointError(f"{path} is not a checkpoint or model of these scripts (no arguments and agent in it)")
    if "iteration" in saved and not (
        {"global_step", "rng"} <= saved.keys() and all(isinstance(saved[k], int) for k in ("iteration", "global_step"))
    ):
        raise CheckpointError(f"checkpoint {path} is incomplete (no progress or random state in it)")
    weights = saved["agent"].values() if isinstance(saved["agent"], dict) else []
    if not all(torch.isfinite(w).all() for w in weights if isinstance(w, torch.Tensor) and w.is_floating_point()):
        raise CheckpointError(f"{path} holds non-finite weights (nan or inf): a diverged run's, refused")
    return saved


def argument_conflicts(saved, current):
    """The flags that differ from the checkpoint's and may not (the budget may if the learning rate is constant)."""
    free = RESUMABLE_CHANGES | (set() if current["anneal_lr"] else {"total_timesteps"})
    why = {"total_timesteps": "; --anneal-lr makes the schedule depend on it"}
    return [
        f"{flag_of(k)} {current[k]} (checkpoint: {saved.get(k)}{why.get(k, '')})"
        for k in sorted(current)
        if k not in free and saved.get(k) != current[k]
    ]


def find_checkpoint(args):
    """(checkpoint, path) of --resume PATH, or for 'auto' the newest valid one of these arguments, or (None, None)."""
    if args.resume != "auto":
        checkpoint = load_checkpoint(args.resume)
        if "iteration" not in checkpoint:
            raise CheckpointError(
                f"{args.resume} is a final model (--save-model), not a checkpoint: resume from "
                "<run>/checkpoints/update_<N>.pt, or with --resume auto"
            )
        if conflicts := argument_conflicts(checkpoint["args"], vars(args)):
            raise CheckpointError(f"arguments conflict with checkpoint {args.resume}: {'; '.join(conflicts)}")
        return checkpoint, args.resume
    first_conflicts = None
    paths = glob.glob(os.path.join(args.run_dir, args.run_name or "*", "checkpoints", "update_*.pt"))
    update_of = lambda path: int(re.fullmatch(r"update_(\d+)\.pt", os.path.basename(path))[1])  # noqa: E731
    for path in sorted(paths, key=lambda path: (update_of(path), os.path.getmtime(path)), reverse=True):
        try:  # the highest update first: file times change with a copy, update numbers do not
            checkpoint = load_checkpoint(path)
            if checkpoint.get("iteration") != update_of(path):
                raise CheckpointError(f"{path} holds update {checkpoint.get('iteration')}, not the one it is named")
        except CheckpointError as e:
            print(f"{e}; trying an older one", file=sys.stderr)
            continue
        if not (conflicts := argument_conflicts(checkpoint["args"], vars(args))):
            return checkpoint, path
        first_conflicts = first_conflicts or conflicts
    if args.run_name is not None and first_conflicts:  # the named run exists: never start another run in its folder
        raise CheckpointError(
            f"arguments conflict with run {args.run_name}'s checkpoints: {'; '.join(first_conflicts)}"
        )
    return None, None


RUN_LOCKS = {}  # run folder: the descriptor by which this process holds the folder's lock while its run lasts


UNLOGGED_RUN_FOLDERS = set()  # the run folder this process made, until its run logs into it


SYSTEM_FOLDERS = ("/dev", "/proc", "/sys")


def lock_run_folder(run_path):
    """An exclusive lock (fcntl.flock) on the run folder, held until the run ends: the kernel drops it when the
    process ends, however it ends, so a killed run leaves no stale lock. One line if another run holds it."""
    with contextlib.suppress(KeyError, OSError):  # this process's earlier run of the folder (in-process callers)
        os.close(RUN_LOCKS.pop(os.path.realpath(run_path)))
    descriptor = os.open(run_path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(descriptor)
        usage_error(
            f"{run_path} is in use: another run holds its lock (wait for it to end, or choose another --run-name)"
        )
    RUN_LOCKS[os.path.realpath(run_path)] = descriptor


def unlock_run_folder(run_path):
    with contextlib.suppress(KeyError, OSError):
        os.close(RUN_LOCKS.pop(os.path.realpath(run_path)))


def claim_run_folder(run_path, checkpoint, own_folder, args):
    """Make and lock run_path, then check that this run may write it (run_folder's rules); one line if not."""
    try:
        made = False  # by this start: another start's folder is never this run's to remove
        with contextlib.suppress(FileExistsError):
            os.makedirs(run_path)
            made = True
        lock_run_folder(run_path)
        if made:  # until the run logs, a refusal (usage_error: here, its state, its environments) removes it again
            UNLOGGED_RUN_FOLDERS.add(run_path)
        used = any(glob.glob(os.path.join(run_path, files)) for files in RUN_FILES)
        if used and checkpoint is not None and (own_folder is None or not os.path.samefile(own_folder, run_path)):
            usage_error(
                f"{run_path} holds another run's files: a resume writes only into its checkpoint's own run folder "
                f"({own_folder or 'none: the checkpoint is not in a checkpoints folder'}) or a new or empty one"
            )
        if used and checkpoint is None:
            if not args.replace_run:
                why = (
                    "--resume found no usable checkpoint in it" if args.resume else "a fresh start would write into it"
                )
                usage_error(
                    f"{run_path} holds a run's files and {why}: continue it with --resume auto, choose another "
                    "--run-name, or move it aside with --replace-run"
                )
            aside = f"{run_path}.replaced-{time.strftime('%Y%m%dT%H%M%S')}"
            os.rename(run_path, aside)
            unlock_run_folder(run_path)
            os.makedirs(run_path)
            lock_run_folder(run_path)
            print(f"--replace-run: the run that was in {run_path} is now in {aside}")
        with tempfile.TemporaryFile(dir=run_path) as f:  # room for the first logs, or a full disk now
            f.write(bytes(1 << 16))
            f.flush()
    except OSError as e:
        usage_error(f"cannot write the run folder {run_path}: {e.strerror}")


def run_folder(args):
    """(checkpoint to resume or None, run folder), args.run_dir and args.run_name set to it, or one error line before
    any environment is built. The folder is --run-dir/--run-name where named, else the checkpoint's own (a copied or
    renamed run writes where it now is), else a new name. One run at a time writes a folder (lock_run_folder). A
    folder that holds a run's files (RUN_FILES) is written only by a resume from its own checkpoint: a fresh start
    into it, or a resume from another run's checkpoint, is refused, or with --replace-run moves it aside."""
    checkpoint, name = None, args.run_name
    for flag, part in (("--run-name", name), ("--exp-name", args.exp_name)):  # every part of a run's name
        if part is not None and (not part.strip() or os.sep in part or part in (".", "..")):
            usage_error(f"{flag} {part!r}: give a folder name (no '{os.sep}', not empty)")
    run_dir = os.path.realpath(args.run_dir)
    if any(run_dir == system or run_dir.startswith(system + os.sep) for system in SYSTEM_FOLDERS):
        usage_error(f"--run-dir {args.run_dir}: a system folder ({run_dir}), not one for runs")
    if args.resume is not None:
        try:
            checkpoint, path = find_checkpoint(args)
        except CheckpointError as e:
            usage_error(str(e))
        if checkpoint is not None:
            checkpoint["resumed_from"] = path  # the run's last good checkpoint until it writes one
        else:  # --resume auto starts what it cannot resume (Slurm's requeue relies on it): said, never silent
            which = f"of run {name} " if name else ""
            print(f"--resume auto: no checkpoint {which}under {args.run_dir}: starting it fresh")
    own_folder = None  # the run folder the checkpoint is in
    if checkpoint is not None and os.path.basename(os.path.dirname(os.path.abspath(path))) == "checkpoints":
        own_folder = os.path.dirname(os.path.dirname(os.path.abspath(path)))
    if checkpoint is not None and name is None:
        if own_folder is None:
            usage_error(f"{path} is not in a run's checkpoints folder: name the run to continue with --run-name")
        args.run_dir, args.run_name = os.path.split(own_folder)
    if checkpoint is not None and checkpoint["iteration"] > args.num_iterations:
        usage_error(
            f"the checkpoint is after update {checkpoint['iteration']}, past --total-timesteps "
            f"{args.total_timesteps} ({args.num_iterations} updates)"
        )
    if args.run_name is None:
        args.run_name = (
            f"{args.env_id.replace('/', '-')}__{args.exp_name}__{args.method}__{args.seed}__{int(time.time())}"
        )
    run_path = os.path.join(args.run_dir, args.run_name)
    claim_run_folder(run_path, checkpoint, own_folder, args)
    return checkpoint, run_path


# How a checkpoint reads and restores each kind of state: (type, read, restore). Restored in place: compiled CUDA
# graphs hold the addresses of Adam's tensors.
STATE_KINDS = [
    ((nn.Module, torch.optim.Optimizer), lambda obj: obj.state_dict(), lambda obj, s: obj.load_state_dict(s)),
    (torch.Generator, lambda obj: obj.get_state(), lambda obj, s: obj.set_state(s)),
    (np.random.Generator, lambda obj: obj.bit_generator.state, lambda obj, s: setattr(obj.bit_generator, "state", s)),
    (deque, list, lambda obj, s: obj.extend(s)),
    (dict, dict, lambda obj, s: [t.copy_(v) for t, v in zip(tensors_of(obj), tensors_of(s))]),  # Adam's
    (object, lambda obj: dict(vars(obj)), lambda obj, s: vars(obj).update(s)),  # running statistics
]


def tensors_of(state):
    """The tensors of {name: tensor or list of tensors}, in order."""
    return [t for value in state.values() for t in (value if isinstance(value, list) else [value])]


def checkpoint_state(args, iteration, global_step, stateful, generators):
    """A checkpoint: the arguments, the progress, stateful's objects' state and every random number generator's."""
    read = lambda obj: next(read for kind, read, _ in STATE_KINDS if isinstance(obj, kind))(obj)  # noqa: E731
    cuda = torch.cuda.get_rng_state_all() if torch.cuda.is_available() and args.cuda else None
    rng = {"python": random.getstate(), "numpy": np.random.get_state(), "torch": torch.get_rng_state(), "cuda": cuda}
    state = {name: read(obj) for name, obj in stateful.items()}
    rng |= {name: read(generator) for name, generator in generators.items()}
    return {"args": vars(args), "iteration": iteration, "global_step": global_step, **state, "rng": rng}


def expected_state(obj):
    """The state a checkpoint must hold for obj: what it reads now, an Adam optimiser's as it is after a step."""
    state = next(read for kind, read, _ in STATE_KINDS if isinstance(obj, kind))(obj)
    if isinstance(obj, torch.optim.Adam):
        params = [p for group in obj.param_groups for p in group["params"]]
        step = torch.zeros((), dtype=torch.float32, device=params[0].device)
        state["state"] = {i: {"step": step, "exp_avg": p, "exp_avg_sq": p} for i, p in enumerate(params)}
    return state


def state_difference(live, saved, where):
    """Where saved differs from live in kind, keys, length, shape or dtype; '' where it fits."""
    if isinstance(live, (torch.Tensor, np.ndarray, np.generic)):  # numpy: an array or a scalar of its shape
        if isinstance(saved, torch.Tensor) != isinstance(live, torch.Tensor) or not hasattr(saved, "dtype"):
            return f"{where} is a {type(saved).__name__}, not a {type(live).__name__}"
        if saved.shape != live.shape or saved.dtype != live.dtype:
            return f"{where} is {saved.dtype} {tuple(saved.shape)}, not {live.dtype} {tuple(live.shape)}"
        return ""
    if isinstance(live, dict):
        if not isinstance(saved, dict) or saved.keys() != live.keys():
            keys = sorted(map(str, saved)) if isinstance(saved, dict) else type(saved).__name__
            return f"{where} holds {keys}, not {sorted(map(str, live))}"
        return next((d for k in live if (d := state_difference(live[k], saved[k], f"{where}[{k!r}]"))), "")
    if isinstance(live, (list, tuple)):
        if not isinstance(saved, type(live)) or len(saved) != len(live):
            entries = f" of {len(saved)}" if isinstance(saved, (list, tuple)) else ""
            return f"{where} is a {type(saved).__name__}{entries}, not a {type(live).__name__} of {len(live)}"
        return next((d for i, x in enumerate(live) if (d := state_difference(x, saved[i], f"{where}[{i}]"))), "")
    kind = lambda x: next((k for k in (bool, numbers.Integral, numbers.Real) if isinstance(x, k)), type(x))  # noqa: E731
    return "" if kind(saved) is kind(live) else f"{where} is a {type(saved).__name__}, not a {type(live).__name__}"


def checkpoint_difference(checkpoint, stateful, generators, args):
    """What in a checkpoint does not fit this run's objects, or its counters out of range; '' if nothing."""
    if checkpoint["global_step"] != checkpoint["iteration"] * checkpoint["args"].get("batch_size", -1):
        return f"global_step {checkpoint['global_step']} is not {checkpoint['iteration']} updates of the run's batch"
    for name, obj in stateful.items():
        if isinstance(obj, deque):  # the recent returns: at most maxlen numbers
            saved = checkpoint.get(name)
            if not isinstance(saved, list) or len(saved) > obj.maxlen:
                return f"{name} is not a list of at most {obj.maxlen} returns"
        elif name not in checkpoint:
            return f"it holds no {name}"
        elif difference := state_difference(expected_state(obj), checkpoint[name], name):
            return difference
    live = checkpoint_state(args, 0, 0, {}, generators)["rng"]
    saved = checkpoint["rng"]  # a CUDA state comes with the machine: not compared
    if not isinstance(saved, dict):
        return f"rng is a {type(saved).__name__}, not a dict"
    return state_difference({**live, "cuda": None}, {**saved, "cuda": None}, "rng")


def restore_state(checkpoint, stateful, generators, run_path, args):
    """A checkpoint's state put back into a new run's objects, once its whole structure is checked against
    theirs; the first update to run and the step count."""
    restore = lambda obj, s: next(put for kind, _, put in STATE_KINDS if isinstance(obj, kind))(obj, s)  # noqa: E731
    if difference := checkpoint_difference(checkpoint, stateful, generators, args):
        usage_error(f"the checkpoint's state does not fit this run: {difference}")
    try:
        for name, obj in stateful.items():
            restore(obj, checkpoint[name])
        for name, generator in generators.items():
            restore(generator, checkpoint["rng"][name])
        random.setstate(checkpoint["rng"]["python"])
        np.random.set_state(checkpoint["rng"]["numpy"])
        torch.set_rng_state(checkpoint["rng"]["torch"])
        if checkpoint["rng"]["cuda"] is not None and torch.cuda.is_available() and args.cuda:
            torch.cuda.set_rng_state_all(checkpoint["rng"]["cuda"])
    except (KeyError, IndexError, TypeError, ValueError, RuntimeError) as e:
        usage_error(f"the checkpoint's state does not fit this run: {type(e).__name__} {str(e).splitlines()[0][:160]}")
    step = checkpoint["global_step"]
    print(f"resuming {run_path} after update {checkpoint['iteration']} (step {step}); {RESUMED_EPISODES}")
    if (written_by := checkpoint["args"].get("git_commit")) != args.git_commit:
        print(
            f"warning: the checkpoint was written by commit {written_by}, this code is {args.git_commit}",
            file=sys.stderr,
        )
    return checkpoint["iteration"] + 1, checkpoint["global_step"]


def write_checkpoint(checkpoint_dir, iteration, state, writer):
    """state as <checkpoint_dir>/update_<iteration>.pt once the logs are on disk; the newest two are kept."""
    os.makedirs(checkpoint_dir, exist_ok=True)
    writer.flush()
    path = os.path.join(checkpoint_dir, f"update_{iteration:06d}.pt")
    update_of = lambda p: int(os.path.basename(p)[len("update_") : -len(".pt")])  # noqa: E731
    earlier = sorted((p for p in glob.glob(os.path.join(checkpoint_dir, "update_*.pt")) if p != path), key=update_of)
    earlier = [p for p in earlier if update_of(p) < iteration]  # later ones are of a branch this run replaces
    save_atomically(state, path, f"; the last good checkpoint is {earlier[-1] if earlier else 'none'}")
    for old in glob.glob(os.path.join(checkpoint_dir, "update_*.pt")):
        if old not in (path, *earlier[-1:]):
            os.remove(old)
    return path


def log_episodes(writer, infos, global_step, recent_returns=None, prefix="charts/"):
    """The episodes that ended at this step (info['episode']), their returns appended to recent_returns."""
    if "episode" not in infos:
        return
    for i in np.flatnonzero(infos["_episode"]):
        if recent_returns is not None:
            recent_returns.append(infos["episode"]["r"][i])
        writer.add_scalar(f"{prefix}episodic_return", infos["episode"]["r"][i], global_step)
        writer.add_scalar(f"{prefix}episodic_length", infos["episode"]["l"][i], global_step)


def update_scalars(lr, sps, minibatch_stats, values, returns, bae_stats):
    """One update's {tag: value} under CleanRL's names: the last minibatch's losses, the mean clipfrac of all."""
    stats = minibatch_stats[-1]
    losses = ("value_loss", "policy_loss", "entropy", "old_approx_kl", "approx_kl", "drac_policy_reg", "drac_value_reg")
    on_device = {f"charts/bae_{name}": value for name, value in bae_stats.items()}
    on_device |= {f"losses/{name}": stats[name] for name in losses if name in stats}
    on_device["losses/clipfrac"] = torch.stack([mb["clipfrac"] for mb in minibatch_stats]).mean()
    scalars = dict(zip(on_device, torch.stack([value.float() for value in on_device.values()]).tolist()))  # one sync
    y_pred, y_true = values.reshape(-1).cpu().numpy(), returns.reshape(-1).cpu().numpy()
    var_y = np.var(y_true)
    scalars["losses/explained_variance"] = np.nan if var_y == 0 else 1 - np.var(y_true - y_pred) / var_y
    scalars["charts/learning_rate"], scalars["charts/SPS"] = float(lr), sps
    return scalars


def check_finite(minibatch_stats, agent, iteration, last_checkpoint):
    """Stop where an update's loss or parameters are not finite, naming the first bad minibatch's terms: one sync."""
    losses = torch.stack([stats["loss"] for stats in minibatch_stats])
    if torch.isfinite(losses).all() & torch.stack([torch.isfinite(p).all() for p in agent.parameters()]).all():
        return
    bad_stats = next((stats for stats in minibatch_stats if not torch.isfinite(stats["loss"])), None)
    if bad_stats is None:
        what = f"parameters after update {iteration}"
    else:
        bad = [name for name, value in bad_stats.items() if name != "loss" and not torch.isfinite(value)]
        what = f"{', '.join(bad) or 'loss (every term finite)'} at update {iteration}"
    raise SystemExit(f"{PROG}: error: non-finite {what}; stopped, last good checkpoint: {last_checkpoint}")


def catch_stop_signals():
    """SIGINT and SIGTERM from before the environments are built: the run ends its update, writes a checkpoint
    and exits 128 + the signal; a second one exits now. Returns (the signals caught, the handlers replaced)."""
    caught = []

    def request_stop(signum, frame):
        if caught:  # a second signal: exit now
            raise SystemExit(128 + signum)
        caught.append(signum)
        message = f"{signal.Signals(signum).name}: finishing this update, then checkpoint and exit"
        print(f"{message} (send it again to exit now)", file=sys.stderr, flush=True)

    return caught, {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}


def shown(path):
    """path as a command line shows it: relative to the working folder where inside it, else absolute."""
    relative = os.path.relpath(os.path.abspath(path))
    return relative if not relative.startswith("..") else os.path.abspath(path)


class RunOutputs:
    """What a run writes (logs, W&B, videos, checkpoints, model) and when a stop signal ends it."""

    def __init__(self, args, path, checkpoint, stop):
        self.args, self.path, self.tracking = args, path, None
        self.last_checkpoint = checkpoint["resumed_from"] if checkpoint else None
        self.stop_signal, self.handlers = stop
        self.updates_done = checkpoint["iteration"] if checkpoint else 0
        if args.track:  # before the writer: wandb mirrors what it writes
            import wandb

            run_id = hashlib.sha1(os.path.abspath(path).encode()).hexdigest()[:16]  # the same on --resume
            where = {"project": args.wandb_project_name, "entity": args.wandb_entity, "name": args.run_name}
            how = {"resume": "allow", "config": vars(args), "sync_tensorboard": True, "save_code": True}
            # W&B's files beside the run folders (<run-dir>/wandb), not in the working folder; not inside the run
            # folder, whose event files W&B watches: it would sync its own copies again and again
            self.tracking = wandb.init(**where, id=run_id, dir=args.run_dir, **how)
        start = checkpoint["global_step"] + 1 if checkpoint else None  # a resume drops what was logged after it
        self.writer = SummaryWriter(path, purge_step=start)
        UNLOGGED_RUN_FOLDERS.discard(path)
        if checkpoint is None:
            table = "\n".join(f"|{k}|{v}|" for k, v in sorted(vars(args).items()))
            self.writer.add_text("hyperparameters", "|param|value|\n|-|-|\n" + table)
        where = ("cpu", "cpu_capability", "native_bf16", "device", "bf16")  # this start's platform
        self.writer.add_text(
            "platform", ", ".join(f"{k} {getattr(args, k)}" for k in where if hasattr(args, k)), start or 0
        )

    def end_update(self, iteration, global_step, scalars, recent_returns, video, state):
        """An update's scalars and progress; a video and a checkpoint when due. True if a stop signal ends the run."""
        args = self.args
        for tag, value in scalars.items():
            self.writer.add_scalar(tag, value, global_step)
        recent = f"{np.mean(recent_returns):.{RETURN_DECIMALS}f}" if recent_returns else "n/a"
        progress = f"update {iteration}/{args.num_iterations}  step {global_step}  SPS {scalars['charts/SPS']}"
        print(f"{progress}  return (last {RETURN_WINDOW} episodes) {recent}", flush=True)
        self.updates_done = iteration
        last = iteration == args.num_iterations
        if args.capture_video and (iteration == 1 or last or iteration % args.video_every == 0):
            os.makedirs(os.path.join(self.path, "videos"), exist_ok=True)
            path = os.path.join(self.path, "videos", f"update_{iteration:06d}.mp4")
            episode_return, frames = record_episode(*video(), path, args.seed + iteration, args.video_max_steps)
            print(f"video: {path} ({frames} frames, return {episode_return:.1f})", flush=True)
            if self.tracking is not None:
                import wandb

                self.tracking.log({"videos/episode": wandb.Video(path, format="mp4"), "global_step": global_step})
        if self.stop_signal or last or (args.checkpoint_every and iteration % args.checkpoint_every == 0):
            folder = os.path.join(self.path, "checkpoints")
            self.last_checkpoint = write_checkpoint(folder, iteration, state(), self.writer)
        if self.stop_signal and not last:  # a signal during the last update ends a complete run: it keeps its model
            print(f"stopped after update {iteration}; continue with --resume auto (checkpoint {self.last_checkpoint})")
        return bool(self.stop_signal) and not last

    def close(self):
        self.writer.close()
        unlock_run_folder(self.path)
        if self.tracking is not None:
            self.tracking.finish()
        for sig, handler in self.handlers.items():  # last: a stop signal until here still finds the run's handler
            signal.signal(sig, handler)

    def finish(self, model):
        """After the run: the final model (--save-model, unless stopped early), where the logs are, the exit status."""
        stopped = self.stop_signal and self.updates_done < self.args.num_iterations
        if self.args.save_model and not stopped:
            save_atomically(model, os.path.join(self.path, "model.pt"))
        tensorboard = os.path.join(sys.prefix, "bin", "tensorboard")  # the one installed with this Python
        tensorboard = (
            shown(tensorboard) if os.path.exists(tensorboard) else shutil.which("tensorboard") or "tensorboard"
        )
        print(f"TensorBoard logs: {shown(self.path)} (to view them: {tensorboard} --logdir {shown(self.path)})")
        if stopped:
            sys.exit(128 + self.stop_signal[0])
        if self.stop_signal:
            print(f"{signal.Signals(self.stop_signal[0]).name} came as the run ended: it ran all its updates")


def record_episode(env, policy, path, seed, max_steps=None):
    """One episode of policy on env as an H.264 MP4 at path, written atomically; (return, frames)."""
    import imageio_ffmpeg

    tmp = f"{path}.tmp.mp4"
    obs, _ = env.reset(seed=seed)
    frame = np.ascontiguousarray(env.render())
    fps = 1 / env.unwrapped.dt if getattr(env.unwrapped, "dt", None) else env.metadata.get("render_fps") or 30
    video = imageio_ffmpeg.write_frames(tmp, frame.shape[1::-1], fps=fps, macro_block_size=1, ffmpeg_log_level="error")
    total, steps, done = 0.0, 0, False
    try:  # ffmpeg fails as a broken pipe or an IOError where the disk is full
        video.send(None)
        video.send(frame)
        while not done and steps != max_steps:
            obs, reward, terminated, truncated, _ = env.step(policy(obs))
            video.send(np.ascontiguousarray(env.render()))
            total, steps, done = total + float(reward), steps + 1, terminated or truncated
        video.close()
        os.replace(tmp, path)
    except (OSError, RuntimeError) as e:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        raise SystemExit(f"{PROG}: error: could not write the video {path}: {str(e).splitlines()[0][:200]}") from None
    return total, steps + 1


def main_with_full_disk_in_one_line(argv=None):
    """main(argv), with a full disk said in one line (the event writer's thread kept quiet)."""
    default_hook = threading.excepthook
    threading.excepthook = lambda hook: None if issubclass(hook.exc_type, OSError) else default_hook(hook)
    try:
        main(argv)
    except OSError as e:
        if e.errno not in (errno.ENOSPC, errno.EDQUOT):
            raise
        sys.exit(f"{PROG}: error: the disk is full ({e.strerror}); the run stopped, its last good checkpoint is kept")


if __name__ == "__main__":
    main_with_full_disk_in_one_line()
