"""PPO with GAE, BAE, RAD or DrAC on Procgen, IMPALA CNN, train on 200 levels / test on all.

One file, in the order it runs: arguments, checkpoints, environments, agent,
rollout and advantages, update, evaluation and logging; then main(), which
runs them in that order. ``--method`` changes four places, each marked
``[method]``: BAE's augmented values (rollout_value_sets) and its advantages
and value targets (advantages_and_returns), RAD's augmented chunks
(minibatch_step), DrAC's regulariser (ppo_loss); flags and TensorBoard names
match ppo_continuous_bae.py.
"""

import argparse
import contextlib
import glob
import hashlib
import importlib.util
import io
import os
import pickle
import pickletools
import random
import signal
import subprocess
import sys
import tempfile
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
from advantage import bae, bae_diagnostics, gae

PROG = "ppo_procgen_bae.py"
RETURN_WINDOW = 100  # episodes whose mean return each update prints
RETURN_DECIMALS = 2

METHODS = ("gae", "bae", "rad", "drac")
GAMES = (
    "bigfish",
    "bossfight",
    "caveflyer",
    "chaser",
    "climber",
    "coinrun",
    "dodgeball",
    "fruitbot",
    "heist",
    "jumper",
    "leaper",
    "maze",
    "miner",
    "ninja",
    "plunder",
    "starpilot",
)
MODES = ("easy", "hard", "extreme", "memory", "exploration")

SEED_RANGE = "[0, 1073741824)"  # procgen seeds are C ints; the test levels add 10,000


class OneLineErrorParser(argparse.ArgumentParser):
    """Bad input: one error line on stderr and exit status 2."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


class DefaultsOnceFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """--help with each flag's default, once: a flag whose default is None states its own in its help."""

    def _get_help_string(self, action):
        return action.help if action.default is None else super()._get_help_string(action)


class Number:
    """An argparse type: an int or a float inside an interval such as "[1, inf)" or "(0, 1]"; nan and the
    infinities never are (an open end at inf means: any finite value)."""

    def __init__(self, kind, interval):
        self.kind, self.interval = kind, interval
        self.low, self.high = (float(bound) for bound in interval[1:-1].split(","))

    def __call__(self, text):
        try:
            value = self.kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected {'an integer' if self.kind is int else 'a number'}, got {text!r}"
            ) from None
        low_ok = value >= self.low if self.interval[0] == "[" else value > self.low
        high_ok = value <= self.high if self.interval[-1] == "]" else value < self.high
        if not (low_ok and high_ok and abs(value) < float("inf")):
            raise argparse.ArgumentTypeError(f"must be in {self.interval}, got {text}")
        return value


def usage_error(message):
    """Bad input found after parsing (an unknown environment, a checkpoint): the parser's error line."""
    OneLineErrorParser(prog=PROG).error(message)


def build_parser():
    p = OneLineErrorParser(
        prog=PROG,
        description=__doc__.splitlines()[0],
        formatter_class=DefaultsOnceFormatter,
    )
    p.add_argument("--env-id", default="starpilot", help=f"Procgen game: {', '.join(GAMES)}")
    p.add_argument("--distribution-mode", default="easy", choices=MODES, help="Procgen difficulty")
    p.add_argument("--num-levels", type=Number(int, "[0, 2147483648)"), default=200, help="training levels (0: all)")
    p.add_argument("--start-level", type=Number(int, "[0, 2147483648)"), default=0, help="first training level")
    p.add_argument("--method", default="bae", choices=METHODS, help="advantage estimator / augmentation baseline")
    p.add_argument(
        "--seed", type=Number(int, SEED_RANGE), default=1, help="seed of python, numpy, torch and the environments"
    )
    p.add_argument(
        "--total-timesteps", type=Number(int, "[1, inf)"), default=25_000_000, help="environment steps to train for"
    )
    p.add_argument("--num-envs", type=Number(int, "[1, inf)"), default=64, help="parallel training environments")
    p.add_argument("--num-steps", type=Number(int, "[1, inf)"), default=256, help="steps per environment per rollout")
    p.add_argument("--num-minibatches", type=Number(int, "[1, inf)"), default=8, help="minibatches per epoch")
    p.add_argument("--update-epochs", type=Number(int, "[1, inf)"), default=3, help="epochs over each rollout")
    p.add_argument("--learning-rate", type=Number(float, "(0, inf)"), default=5e-4, help="Adam learning rate")
    p.add_argument(
        "--anneal-lr",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="anneal the learning rate linearly to 0",
    )
    p.add_argument("--gamma", type=Number(float, "(0, 1]"), default=0.999, help="discount factor")
    p.add_argument("--gae-lambda", type=Number(float, "[0, 1]"), default=0.95, help="lambda of GAE and BAE")
    p.add_argument(
        "--norm-adv", action=argparse.BooleanOptionalAction, default=True, help="normalise advantages per minibatch"
    )
    p.add_argument("--clip-coef", type=Number(float, "(0, inf)"), default=0.2, help="PPO surrogate clipping")
    p.add_argument(
        "--clip-vloss", action=argparse.BooleanOptionalAction, default=True, help="clip the value loss as PPO does"
    )
    p.add_argument("--ent-coef", type=Number(float, "[0, inf)"), default=0.01, help="entropy bonus coefficient")
    p.add_argument("--vf-coef", type=Number(float, "[0, inf)"), default=0.5, help="value loss coefficient")
    p.add_argument("--max-grad-norm", type=Number(float, "(0, inf)"), default=0.5, help="gradient clipping norm")
    p.add_argument(
        "--target-kl",
        type=Number(float, "(0, inf)"),
        default=None,
        help="stop the epochs early past this approximate KL",
    )
    p.add_argument(
        "--aug",
        default="cutout_color",
        help=f"augmentation for bae/rad/drac: {', '.join(augmentations.names('image'))}",
    )
    p.add_argument(
        "--bae-num-augs",
        type=Number(int, "[1, inf)"),
        default=1,
        help="BAE: augmented copies M of the rollout (paper: 1)",
    )
    p.add_argument(
        "--bae-value-target",
        default="mean",
        choices=("mean", "clean", "original"),
        help="BAE value target: mean = A_BAE + mean_i V_i; clean = A_BAE + V_0; "
        "original = A_GAE + mean_i V_i (the authors' released code)",
    )
    p.add_argument(
        "--bae-chunk",
        type=Number(int, "[1, inf)"),
        default=None,
        help="BAE: images per batched value pass after the rollout (default: 2048 on CUDA, 128 on "
        "a CPU, where large batches run slower: scripts/bench_value_pass.py)",
    )
    p.add_argument(
        "--update-chunk",
        type=Number(int, "[1, inf)"),
        default=None,
        help="images per forward/backward pass in the update; gradients accumulate over the "
        "minibatch (default: the whole minibatch on CUDA, 512 on a CPU, where it is faster "
        "and bounds peak memory)",
    )
    p.add_argument(
        "--drac-coef",
        type=Number(float, "[0, inf)"),
        default=0.1,
        help="DrAC: weight of the policy and value regularisers",
    )
    p.add_argument(
        "--num-eval-envs",
        type=Number(int, "[1, inf)"),
        default=64,
        help="test environments on the full level distribution",
    )
    p.add_argument(
        "--eval-every",
        type=Number(int, "[1, inf)"),
        default=4,
        help="evaluate on the test environments every N updates",
    )
    p.add_argument(
        "--eval-steps", type=Number(int, "[1, inf)"), default=256, help="steps per test environment per evaluation"
    )
    p.add_argument(
        "--eval-greedy",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="test with the argmax action; --no-eval-greedy samples it (scripts/evaluate.py's --greedy means the same)",
    )
    p.add_argument(
        "--bf16",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="run the network under bfloat16 autocast (CPU and CUDA)",
    )
    p.add_argument("--cuda", action=argparse.BooleanOptionalAction, default=True, help="use CUDA when available")
    p.add_argument(
        "--torch-deterministic",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="torch.backends.cudnn.deterministic",
    )
    p.add_argument(
        "--num-threads", type=Number(int, "[1, inf)"), default=None, help="torch CPU threads (default: torch's choice)"
    )
    p.add_argument("--exp-name", default=os.path.basename(__file__)[: -len(".py")], help="experiment name")
    p.add_argument("--run-dir", default="runs", help="TensorBoard logs go to <run-dir>/<run name>")
    p.add_argument(
        "--run-name", default=None, help="run folder name (default: <env>__<exp-name>__<method>__<seed>__<unix time>)"
    )
    p.add_argument(
        "--checkpoint-every",
        type=Number(int, "[0, inf)"),
        default=25,
        help="write a checkpoint every N updates into <run>/checkpoints (0: only on stop and at the end)",
    )
    p.add_argument(
        "--resume",
        default=None,
        help="'auto': continue the newest valid checkpoint of a run with the same arguments "
        "(start afresh if none, refused if the --run-name folder holds conflicting ones); or a checkpoint path",
    )
    p.add_argument(
        "--save-model",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="write the final model to <run>/model.pt (for scripts/evaluate.py)",
    )
    p.add_argument(
        "--capture-video",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="record an episode of the current policy to <run>/videos/update_<N>.mp4 after update 1, "
        "every --video-every updates and after the last, on an environment of its own",
    )
    p.add_argument(
        "--video-every", type=Number(int, "[1, inf)"), default=200, help="updates between videos (--capture-video)"
    )
    p.add_argument(
        "--video-max-steps",
        type=Number(int, "[1, inf)"),
        default=None,
        help="end a recorded episode after this many steps (default: the whole episode)",
    )
    p.add_argument(
        "--track",
        action=argparse.BooleanOptionalAction,
        default=False,
        help="also log to Weights & Biases (TensorBoard synced, hyperparameters as config); "
        "WANDB_MODE=offline writes a local run for `wandb sync`",
    )
    p.add_argument("--wandb-project-name", default="bae-ppo", help="Weights & Biases project (--track)")
    p.add_argument("--wandb-entity", default=None, help="Weights & Biases team or user (--track)")
    return p


def parse_args(argv=None):
    p = build_parser()
    args = p.parse_args(argv)

    if args.track and importlib.util.find_spec("wandb") is None:
        p.error("--track needs Weights & Biases, which is not installed: pip install wandb")

    if args.env_id not in GAMES:
        p.error(f"unknown Procgen game '{args.env_id}' (choose from: {', '.join(GAMES)})")
    args.batch_size = args.num_envs * args.num_steps
    if args.batch_size % args.num_minibatches:
        p.error(
            f"--num-minibatches {args.num_minibatches} does not divide the batch "
            f"num-envs x num-steps = {args.batch_size}"
        )
    if args.total_timesteps < args.batch_size:
        p.error(f"--total-timesteps {args.total_timesteps} is less than one rollout ({args.batch_size} steps)")
    args.minibatch_size = args.batch_size // args.num_minibatches
    on_cuda = args.cuda and torch.cuda.is_available()
    if args.bae_chunk is None:
        args.bae_chunk = 2048 if on_cuda else 128
    if args.update_chunk is None:
        args.update_chunk = args.minibatch_size if on_cuda else 512
    args.num_iterations = args.total_timesteps // args.batch_size
    try:
        augmentations.make(args.aug, "image")
    except ValueError as e:
        p.error(str(e))
    return args


# Checkpoints

# Arguments that may change when a run is resumed; every other one must match.
RESUMABLE_CHANGES = {
    "resume",
    "run_name",
    "run_dir",
    "checkpoint_every",
    "save_model",
    "cuda",
    "num_threads",
    "git_commit",
    "track",
    "wandb_project_name",
    "wandb_entity",
    "capture_video",
    "video_every",
    "video_max_steps",
} | {"bae_chunk", "update_chunk"}  # this script's own: how the same update runs


class CheckpointError(Exception):
    pass


def git_commit():
    """The commit of this file's checkout, with '-dirty' if tracked files changed; None outside git."""

    def git(*command):
        return subprocess.run(
            ["git", "-C", os.path.dirname(os.path.abspath(__file__)), *command],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()

    try:
        return git("rev-parse", "HEAD") + ("-dirty" if git("status", "--porcelain", "--untracked-files=no") else "")
    except (OSError, subprocess.CalledProcessError):
        return None


def save_atomically(obj, path, on_failure=""):
    """Write to a temporary file, then rename: a kill never leaves a half-written file. A write that fails (a
    full disk) removes the temporary file and exits with one line, ending with on_failure."""
    data = io.BytesIO()
    torch.save(obj, data)  # in memory first: torch's file writer reports a full disk as an iostream error
    tmp = f"{path}.tmp"
    try:
        with open(tmp, "wb") as f:
            f.write(data.getbuffer())
        os.replace(tmp, path)
    except OSError as e:
        with contextlib.suppress(OSError):
            os.remove(tmp)
        raise SystemExit(f"{PROG}: error: could not write {path}: {e.strerror}{on_failure}") from None


# Besides tensors and plain containers, checkpoints and models hold numpy arrays and scalars (normalisation
# statistics, numpy's RNG state). Loading allows these types and nothing else: a file that would run code is refused.
NUMPY_TYPES = [
    np.core.multiarray._reconstruct,
    np.core.multiarray.scalar,
    np.ndarray,
    np.dtype,
    *(type(np.dtype(t)) for t in (np.float64, np.float32, np.uint32, np.int64)),
]


def names_a_callable(path):
    """Whether the pickle of a file (torch's zip format, or a bare or legacy pickle), read as far as it parses,
    names a callable to import: what a file that runs code on load must do."""
    ops = set()
    try:
        if zipfile.is_zipfile(path):
            with zipfile.ZipFile(path) as archive:
                data = archive.read(next(n for n in archive.namelist() if n.endswith("data.pkl")))
        else:
            with open(path, "rb") as f:
                data = f.read()
        for op, _, _ in pickletools.genops(data):
            ops.add(op.name)
    except Exception:  # read up to where it stops parsing
        pass
    return bool({"GLOBAL", "STACK_GLOBAL", "INST", "OBJ"} & ops)


def load_checkpoint(path):
    """A checkpoint or model file, loaded without running code (weights_only); bad ones raise CheckpointError
    with what the file is and what to pass instead."""
    if os.path.isdir(path):
        raise CheckpointError(f"{path} is a folder: pass a file in it, such as <run>/checkpoints/update_<N>.pt")
    if not os.path.exists(path):
        raise CheckpointError(f"{path}: no such file")
    try:
        with torch.serialization.safe_globals(NUMPY_TYPES):
            saved = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        if "Unsupported global" in str(e) or names_a_callable(path):
            raise CheckpointError(
                f"{path} holds objects other than tensors, numpy arrays and plain containers: "
                "refused, loading it could run code"
            ) from None
        raise CheckpointError(f"checkpoint {path} is truncated or corrupt ({type(e).__name__})") from None
    except Exception as e:
        raise CheckpointError(f"checkpoint {path} is truncated or corrupt ({type(e).__name__})") from None
    if not isinstance(saved, dict) or not isinstance(saved.get("args"), dict) or "agent" not in saved:
        raise CheckpointError(f"{path} is not a checkpoint or model of these scripts (no arguments and agent in it)")
    return saved


def argument_conflicts(saved, current):
    """The flags that differ from the checkpoint's and may not. The budget may: with a constant learning rate
    nothing depends on it, so a run continued to a larger --total-timesteps is the run started with it."""
    derived = {"batch_size", "minibatch_size", "num_iterations"}  # they follow from the flags compared
    changeable = RESUMABLE_CHANGES | derived | (set() if current["anneal_lr"] else {"total_timesteps"})
    return [
        f"--{k.replace('_', '-')} {current[k]} (checkpoint: {saved.get(k)}"
        + ("; --anneal-lr makes the schedule depend on it)" if k == "total_timesteps" else ")")
        for k in sorted(current)
        if k not in changeable and saved.get(k) != current[k]
    ]


def find_checkpoint(args):
    """The checkpoint to resume and its path: --resume PATH, or for 'auto' the newest valid one under
    --run-dir (of --run-name if given) whose arguments match; (None, None) when there is none."""
    current = vars(args)
    if args.resume != "auto":
        checkpoint = load_checkpoint(args.resume)
        if "iteration" not in checkpoint:
            raise CheckpointError(
                f"{args.resume} is a final model (--save-model), not a checkpoint: resume from "
                "<run>/checkpoints/update_<N>.pt, or with --resume auto"
            )
        conflicts = argument_conflicts(checkpoint["args"], current)
        if conflicts:
            raise CheckpointError(f"arguments conflict with checkpoint {args.resume}: {'; '.join(conflicts)}")
        return checkpoint, args.resume
    pattern = os.path.join(args.run_dir, args.run_name or "*", "checkpoints", "update_*.pt")
    conflicts = None
    for path in sorted(glob.glob(pattern), key=os.path.getmtime, reverse=True):
        try:
            checkpoint = load_checkpoint(path)
        except CheckpointError as e:
            print(f"{e}; trying an older one", file=sys.stderr)
            continue
        conflicts = conflicts or argument_conflicts(checkpoint["args"], current)
        if not argument_conflicts(checkpoint["args"], current):
            return checkpoint, path
    if args.run_name is not None and conflicts:  # the named run exists: never start another run in its folder
        raise CheckpointError(f"arguments conflict with run {args.run_name}'s checkpoints: {'; '.join(conflicts)}")
    return None, None


def resolve_run(args):
    """The checkpoint to resume (None for a new run); sets the run folder, --run-dir/--run-name where named, else
    the checkpoint's own, never the folder its arguments name (a copied or renamed run writes where it now is).
    Bad input exits with one line."""
    checkpoint = None
    if args.resume is not None:
        try:
            checkpoint, path = find_checkpoint(args)
        except CheckpointError as e:
            usage_error(str(e))
        if checkpoint is not None and args.run_name is None:
            checkpoints_dir = os.path.dirname(os.path.abspath(path))
            if os.path.basename(checkpoints_dir) != "checkpoints":
                usage_error(f"{path} is not in a run's checkpoints folder: name the run to continue with --run-name")
            args.run_dir, args.run_name = os.path.split(os.path.dirname(checkpoints_dir))
        if checkpoint is not None:
            if checkpoint["iteration"] > args.num_iterations:
                usage_error(
                    f"the checkpoint is after update {checkpoint['iteration']}, past --total-timesteps "
                    f"{args.total_timesteps} ({args.num_iterations} updates)"
                )
    if args.run_name is None:
        args.run_name = (
            f"{args.env_id.replace('/', '-')}__{args.exp_name}__{args.method}__{args.seed}__{int(time.time())}"
        )
    return checkpoint


def writable_run_folder(args):
    """<run-dir>/<run name>; one error line where it cannot be created or written, checked before any env is
    built (and removed again if new: a run refused later leaves nothing)."""
    run_path = os.path.join(args.run_dir, args.run_name)
    new = not os.path.exists(run_path)
    try:
        os.makedirs(run_path, exist_ok=True)
        with tempfile.TemporaryFile(dir=run_path) as f:  # room for the first logs, or a full disk now
            f.write(bytes(1 << 16))
            f.flush()
    except OSError as e:
        usage_error(f"cannot write the run folder {run_path}: {e.strerror}")
    if new:
        os.rmdir(run_path)
    return run_path


def rng_states(device, aug_generator):
    """The state of every random number generator both scripts draw from."""
    return {
        "python": random.getstate(),
        "numpy": np.random.get_state(),
        "torch": torch.get_rng_state(),
        "cuda": torch.cuda.get_rng_state_all() if device.type == "cuda" else None,
        "aug": aug_generator.get_state(),
    }


def restore_rng_states(states, device, aug_generator):
    random.setstate(states["python"])
    np.random.set_state(states["numpy"])
    torch.set_rng_state(states["torch"])
    if device.type == "cuda" and states["cuda"] is not None:
        torch.cuda.set_rng_state_all(states["cuda"])
    aug_generator.set_state(states["aug"])


def announce_resume(checkpoint, run_path, args):
    print(
        f"resuming {run_path} after update {checkpoint['iteration']} (step {checkpoint['global_step']}); "
        f"the environments start fresh episodes"
    )
    if checkpoint["args"].get("git_commit") != args.git_commit:
        print(
            f"warning: the checkpoint was written by commit {checkpoint['args'].get('git_commit')}, "
            f"this code is {args.git_commit}",
            file=sys.stderr,
        )


def write_checkpoint(checkpoint_dir, iteration, state, writer):
    """state as <checkpoint_dir>/update_<iteration>.pt once the logs it covers are on disk; keeps the newest
    two (the older is the fallback if the newest is damaged). Returns its path."""
    os.makedirs(checkpoint_dir, exist_ok=True)
    writer.flush()
    path = os.path.join(checkpoint_dir, f"update_{iteration:06d}.pt")
    previous = sorted(glob.glob(os.path.join(checkpoint_dir, "update_*.pt")))
    save_atomically(state, path, f"; the last good checkpoint is {previous[-1] if previous else 'none'}")
    for old in sorted(glob.glob(os.path.join(checkpoint_dir, "update_*.pt")))[:-2]:
        os.remove(old)
    return path


def training_state(args, iteration, global_step, agent, optimizer, reward_normalizer, aug_generator, recent_returns):
    """What a checkpoint holds: everything a resumed run continues from."""
    return {
        "args": vars(args),
        "iteration": iteration,
        "global_step": global_step,
        "agent": agent.state_dict(),
        "optimizer": optimizer.state_dict(),
        "return_rms": dict(vars(reward_normalizer.return_rms)),
        "rng": rng_states(next(agent.parameters()).device, aug_generator),
        "recent_returns": list(recent_returns),
    }


def restore_training_state(checkpoint, agent, optimizer, reward_normalizer, aug_generator, recent_returns):
    """Put a checkpoint's state (training_state) back into a new run's objects, in place."""
    agent.load_state_dict(checkpoint["agent"])
    optimizer.load_state_dict(checkpoint["optimizer"])
    vars(reward_normalizer.return_rms).update(checkpoint["return_rms"])
    restore_rng_states(checkpoint["rng"], next(agent.parameters()).device, aug_generator)
    recent_returns.extend(checkpoint["recent_returns"])


# Environments


class ProcgenVectorEnv(gym.vector.VectorEnv):
    """procgen's native gym3 vector env behind gymnasium's VectorEnv API.

    Procgen resets a finished episode itself: the step that ends it returns the
    next episode's first frame (SAME_STEP autoreset). Procgen does not expose
    the final frame, so ``info`` has no ``final_obs``; ``info["level_seed"]``
    gives each env's current level. Procgen cannot be reset or reseeded after
    it is built: ``reset()`` returns the current observations.
    """

    metadata = {"autoreset_mode": gym.vector.AutoresetMode.SAME_STEP}

    def __init__(self, num_envs, env_name, num_levels, start_level, distribution_mode, seed):
        with contextlib.redirect_stderr(io.StringIO()):  # procgen imports old gym, which prints a notice
            from procgen import ProcgenGym3Env
        self.env = ProcgenGym3Env(
            num=num_envs,
            env_name=env_name,
            num_levels=num_levels,
            start_level=start_level,
            distribution_mode=distribution_mode,
            rand_seed=seed,
        )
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


# Videos (--capture-video): a render environment of their own, so the training stream is untouched.


class ProcgenRenderEnv(gym.Env):
    """One Procgen env on the training levels with 512x512 rgb_array frames, for videos. Procgen
    cannot be reset: an episode ends where procgen starts the next, so build one per episode."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 15}

    def __init__(self, args, seed):
        with contextlib.redirect_stderr(io.StringIO()):
            from procgen import ProcgenGym3Env
        self.env = ProcgenGym3Env(
            num=1,
            env_name=args.env_id,
            num_levels=args.num_levels,
            start_level=args.start_level,
            distribution_mode=args.distribution_mode,
            rand_seed=seed,
            render_mode="rgb_array",
        )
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


def record_episode(env, policy, path, seed, max_steps=None):
    """One episode of policy (observation -> action) on env, every frame from the reset on, as an MP4
    at path (H.264 through imageio-ffmpeg's ffmpeg; written to a temporary name, then renamed).
    Returns (return, frames)."""
    import imageio_ffmpeg

    tmp = f"{path}.tmp.mp4"
    obs, _ = env.reset(seed=seed)
    frame = np.ascontiguousarray(env.render())
    video = imageio_ffmpeg.write_frames(
        tmp,
        (frame.shape[1], frame.shape[0]),
        fps=env.metadata.get("render_fps") or 30,
        macro_block_size=1,
        ffmpeg_log_level="error",
    )
    video.send(None)
    video.send(frame)
    total, steps, done = 0.0, 0, False
    while not done and steps != max_steps:
        obs, reward, terminated, truncated, _ = env.step(policy(obs))
        video.send(np.ascontiguousarray(env.render()))
        total, steps, done = total + float(reward), steps + 1, terminated or truncated
    video.close()
    os.replace(tmp, path)
    return total, steps + 1


def make_train_envs(args, seed):
    envs = ProcgenVectorEnv(args.num_envs, args.env_id, args.num_levels, args.start_level, args.distribution_mode, seed)
    envs = gym.wrappers.vector.RecordEpisodeStatistics(envs)  # raw returns, before normalisation
    envs = gym.wrappers.vector.NormalizeReward(envs, gamma=args.gamma)
    return gym.wrappers.vector.ClipReward(envs, -10, 10)


def make_test_envs(args, seed):
    """The full level distribution of the same mode; no reward normalisation."""
    envs = ProcgenVectorEnv(args.num_eval_envs, args.env_id, 0, 0, args.distribution_mode, seed)
    return gym.wrappers.vector.RecordEpisodeStatistics(envs)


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

    def forward(self, x):
        return x + self.conv1(torch.relu(self.conv0(torch.relu(x))))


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
            *layers, nn.Flatten(), nn.ReLU(), nn.Linear(in_channels * side * side, 256), nn.ReLU()
        )
        self.actor = layer_init(nn.Linear(256, num_actions), std=0.01)
        self.critic = layer_init(nn.Linear(256, 1), std=1.0)

    def forward(self, images):
        """uint8 images [B, 64, 64, 3] -> (logits [B, A], values [B]), both float32.

        The NHWC images are viewed as NCHW, which is channels_last memory."""
        hidden = self.network(images.permute(0, 3, 1, 2).float() / 255.0)
        return self.actor(hidden).float(), self.critic(hidden).squeeze(-1).float()


# Rollout and advantages


def log_episodes(writer, infos, global_step, recent_returns=None, prefix="charts/"):
    """The episodes that ended at this step (RecordEpisodeStatistics' info["episode"]); their returns are
    also appended to recent_returns."""
    if "episode" not in infos:
        return
    for i in np.flatnonzero(infos["_episode"]):
        if recent_returns is not None:
            recent_returns.append(infos["episode"]["r"][i])
        writer.add_scalar(f"{prefix}episodic_return", infos["episode"]["r"][i], global_step)
        writer.add_scalar(f"{prefix}episodic_length", infos["episode"]["l"][i], global_step)


def rollout_value_sets(agent, obs, values, next_value, args, augment, aug_generator, autocast):
    """Values [M+1, T+1, N] of the rollout's observations obs [T+1, N, 64, 64, 3] with the rollout's
    parameters: the clean ones (values [T, N] and next_value [N], from the rollout), and for BAE those of M
    augmented copies after them."""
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


def advantages_and_returns(args, rewards, value_sets, dones, last_done):
    """Advantages and value targets [T, N] (Algorithm 1, line 10) from value_sets [M+1, T+1, N], the
    clean values first and, for BAE, those of the M augmented copies after them."""
    values, next_value = value_sets[0, :-1], value_sets[0, -1]
    if args.method != "bae":
        advantages = gae(rewards, values, dones, next_value, last_done, args.gamma, args.gae_lambda)
        return advantages, advantages + values
    # [method] BAE: Eq. 3-5 over the M+1 value sets; the value target by --bae-value-target.
    advantages = bae(rewards, value_sets[:, :-1], dones, value_sets[:, -1], last_done, args.gamma, args.gae_lambda)
    if args.bae_value_target == "mean":
        return advantages, advantages + value_sets[:, :-1].mean(0)
    if args.bae_value_target == "clean":
        return advantages, advantages + values
    gae_advantages = gae(rewards, values, dones, next_value, last_done, args.gamma, args.gae_lambda)
    return advantages, gae_advantages + value_sets[:, :-1].mean(0)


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
    """One gradient step on the minibatch mb_inds of batch. Gradients accumulate over chunks of
    --update-chunk images: the minibatch's gradient, with peak memory bounded by the chunk; so do the
    returned statistics (each chunk's mean weighted by its share of the minibatch)."""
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


# Logging, videos, signals and the finite checks


def start_tracking(args, run_path):
    """--track: a Weights & Biases run that mirrors the TensorBoard logs, resumed with the run."""
    if not args.track:
        return None
    import wandb

    run_id = hashlib.sha1(os.path.abspath(run_path).encode()).hexdigest()[:16]  # the same on --resume
    return wandb.init(
        project=args.wandb_project_name,
        entity=args.wandb_entity,
        name=args.run_name,
        id=run_id,
        resume="allow",
        config=vars(args),
        sync_tensorboard=True,
        save_code=True,
    )


def open_writer(args, run_path, checkpoint):
    """TensorBoard's writer; on resume it drops what the stopped run logged after its checkpoint."""
    writer = SummaryWriter(run_path, purge_step=checkpoint["global_step"] + 1 if checkpoint else None)
    if checkpoint is None:
        writer.add_text(
            "hyperparameters", "|param|value|\n|-|-|\n" + "\n".join(f"|{k}|{v}|" for k, v in sorted(vars(args).items()))
        )
    return writer


def catch_stop_signals():
    """SIGINT / SIGTERM: finish the current update, checkpoint, exit; a second signal exits at once.
    Returns the list the first signal goes into and the handlers to put back."""
    stop_signal = []

    def request_stop(signum, frame):
        if stop_signal:
            raise SystemExit(128 + signum)
        stop_signal.append(signum)
        print(
            f"{signal.Signals(signum).name}: finishing this update, then checkpoint and exit "
            f"(send it again to exit now)",
            file=sys.stderr,
            flush=True,
        )

    return stop_signal, {sig: signal.signal(sig, request_stop) for sig in (signal.SIGINT, signal.SIGTERM)}


def check_loss(stats, iteration, last_checkpoint):
    """Stop, naming the non-finite terms, when a minibatch's loss is not finite (one host sync per minibatch)."""
    if not torch.isfinite(stats["loss"]):
        bad = [name for name, value in stats.items() if name != "loss" and not torch.isfinite(value)]
        raise SystemExit(
            f"{PROG}: error: non-finite {', '.join(bad) or 'loss (every term finite)'} at update {iteration}; "
            f"stopped, last good checkpoint: {last_checkpoint}"
        )


def check_parameters(agent, iteration, last_checkpoint):
    if not all(torch.isfinite(param).all() for param in agent.parameters()):
        raise SystemExit(
            f"{PROG}: error: non-finite parameters after update {iteration}; "
            f"stopped, last good checkpoint: {last_checkpoint}"
        )


def log_update(
    writer, args, iteration, global_step, lr, sps, stats, clipfracs, value_sets, returns, recent_returns, bae_stats
):
    """One update's scalars, under CleanRL's names, and its progress line."""
    values = value_sets[0, :-1]
    for name, value in bae_stats.items():  # BAE: how far its copies' values and its advantages are from GAE's
        writer.add_scalar(f"charts/bae_{name}", value.item(), global_step)
    y_pred, y_true = values.reshape(-1).cpu().numpy(), returns.reshape(-1).cpu().numpy()
    var_y = np.var(y_true)
    explained_var = np.nan if var_y == 0 else 1 - np.var(y_true - y_pred) / var_y
    writer.add_scalar("charts/learning_rate", lr, global_step)
    for name in (
        "value_loss",
        "policy_loss",
        "entropy",
        "old_approx_kl",
        "approx_kl",
        "drac_policy_reg",
        "drac_value_reg",
    ):
        if name in stats:
            writer.add_scalar(f"losses/{name}", stats[name].item(), global_step)
    writer.add_scalar("losses/clipfrac", torch.stack(clipfracs).mean().item(), global_step)
    writer.add_scalar("losses/explained_variance", explained_var, global_step)
    writer.add_scalar("charts/SPS", sps, global_step)
    recent_return = f"{np.mean(recent_returns):.{RETURN_DECIMALS}f}" if recent_returns else "n/a"
    print(
        f"update {iteration}/{args.num_iterations}  step {global_step}  SPS {sps}  "
        f"return (last {RETURN_WINDOW} episodes) {recent_return}",
        flush=True,
    )


def save_video(run_path, iteration, env, policy, seed, max_steps, tracking, global_step):
    """An episode of policy on env to <run>/videos/update_<N>.mp4 (record_episode); printed, and with
    --track logged to W&B."""
    os.makedirs(os.path.join(run_path, "videos"), exist_ok=True)
    path = os.path.join(run_path, "videos", f"update_{iteration:06d}.mp4")
    episode_return, frames = record_episode(env, policy, path, seed, max_steps)
    print(f"video: {path} ({frames} frames, return {episode_return:.1f})", flush=True)
    if tracking is not None:
        import wandb

        tracking.log({"videos/episode": wandb.Video(path, format="mp4"), "global_step": global_step})


def evaluate_test_levels(agent, test_envs, test_obs, args, writer, global_step, autocast):
    """--eval-steps steps of the test environments (the full level distribution), their episodes carried over
    between evaluations and logged as charts/test_episodic_return. Returns the next test observations.
    Actions are sampled with a generator of its own: how often the test levels are played (--eval-every,
    the extra evaluation after the last update) changes nothing in training."""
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


def video_policy(agent, seed, iteration, autocast):
    """The current policy for a video, its actions sampled with a generator of its own."""
    generator = torch.Generator().manual_seed(seed * 100_003 + iteration)
    device = next(agent.parameters()).device

    def policy(obs):
        with torch.inference_mode(), autocast():
            logits = agent(torch.as_tensor(obs, device=device)[None])[0]
        return torch.multinomial(torch.softmax(logits.float().cpu(), -1), 1, generator=generator).item()

    return policy


def cpu_has_native_bf16():
    """Whether oneDNN runs bfloat16 natively on this CPU (AVX-512 BF16 or AMX); elsewhere it is emulated."""
    return torch.ops.mkldnn._is_mkldnn_bf16_supported()


def main(argv=None):
    args = parse_args(argv)
    random.seed(args.seed)
    np.random.seed(args.seed)
    torch.manual_seed(args.seed)
    torch.backends.cudnn.deterministic = args.torch_deterministic
    if args.num_threads is not None:
        torch.set_num_threads(args.num_threads)
    device = torch.device("cuda" if torch.cuda.is_available() and args.cuda else "cpu")
    autocast = lambda: torch.autocast(device.type, dtype=torch.bfloat16, enabled=args.bf16)  # noqa: E731
    if args.bf16 and device.type == "cpu" and not cpu_has_native_bf16():
        print(
            "warning: --bf16 on a CPU without native bfloat16 (no AVX-512 BF16 or AMX): it is emulated and float32 "
            "is faster here (scripts/bench_procgen.py measures both)",
            file=sys.stderr,
        )
    aug_generator = torch.Generator(device=device).manual_seed(args.seed)
    augment = augmentations.make(args.aug, "image")

    checkpoint = resolve_run(args)
    run_path = writable_run_folder(args)
    args.git_commit = git_commit()  # logged with the hyperparameters: one code version per comparison
    first_iteration, global_step = (
        (1, 0) if checkpoint is None else (checkpoint["iteration"] + 1, checkpoint["global_step"])
    )
    # A resumed run starts fresh episodes: procgen can only be seeded when it is built.
    envs = make_train_envs(args, args.seed + first_iteration - 1)
    reward_normalizer = envs.env  # ClipReward(NormalizeReward(...))
    test_envs = make_test_envs(args, args.seed + 10_000 + first_iteration - 1)
    if args.capture_video:
        make_render_env(args, args.seed)  # before training: one error line if videos cannot be made
    agent = Agent(envs.single_action_space.n).to(device, memory_format=torch.channels_last)
    optimizer = torch.optim.Adam(agent.parameters(), lr=args.learning_rate, eps=1e-5, fused=True)

    T, N = args.num_steps, args.num_envs
    # uint8, scaled inside the model; slot T holds the observation after the rollout.
    obs = torch.zeros((T + 1, N, 64, 64, 3), dtype=torch.uint8, device=device)
    actions = torch.zeros((T, N), dtype=torch.long, device=device)
    logprobs = torch.zeros((T, N), device=device)
    values = torch.zeros((T, N), device=device)
    rewards_host = np.zeros((T, N), dtype=np.float32)  # copied to the device once per rollout
    dones_host = np.zeros((T, N), dtype=np.float32)
    recent_returns = deque(maxlen=RETURN_WINDOW)

    checkpoint_dir, last_checkpoint = os.path.join(run_path, "checkpoints"), None
    if checkpoint is not None:
        restore_training_state(checkpoint, agent, optimizer, reward_normalizer, aug_generator, recent_returns)
        announce_resume(checkpoint, run_path, args)
    tracking = start_tracking(args, run_path)  # before the writer: wandb mirrors what it writes
    writer = open_writer(args, run_path, checkpoint)
    stop_signal, previous_handlers = catch_stop_signals()

    start_time, start_step = time.time(), global_step
    next_obs = torch.as_tensor(envs.reset()[0], device=device)
    next_done_host = np.zeros(N, dtype=np.float32)
    test_obs = torch.as_tensor(test_envs.reset()[0], device=device)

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
                    log_episodes(writer, infos, global_step, recent_returns)

                obs[T] = next_obs
                rewards = torch.as_tensor(rewards_host, device=device)
                dones = torch.as_tensor(dones_host, device=device)
                next_done = torch.as_tensor(next_done_host, device=device)
                with autocast():
                    next_value = agent(next_obs)[1]
                value_sets = rollout_value_sets(
                    agent, obs, values, next_value, args, augment, aug_generator, autocast
                )  # [M+1, T+1, N]
                advantages, returns = advantages_and_returns(args, rewards, value_sets, dones, next_done)
                bae_stats = (
                    {}
                    if args.method != "bae"
                    else bae_diagnostics(
                        rewards, value_sets[:, :-1], dones, value_sets[:, -1], next_done, args.gamma, args.gae_lambda
                    )
                )

            batch = {
                "obs": obs[:T].reshape(-1, 64, 64, 3),
                "actions": actions.reshape(-1),
                "logprobs": logprobs.reshape(-1),
                "advantages": advantages.reshape(-1),
                "returns": returns.reshape(-1),
                "values": values.reshape(-1),
            }

            # PPO update
            clipfracs = []
            for epoch in range(args.update_epochs):
                b_inds = torch.randperm(args.batch_size, device=device)
                for start in range(0, args.batch_size, args.minibatch_size):
                    stats = minibatch_step(
                        agent,
                        optimizer,
                        batch,
                        b_inds[start : start + args.minibatch_size],
                        args,
                        augment,
                        aug_generator,
                        autocast,
                    )
                    check_loss(stats, iteration, last_checkpoint)
                    clipfracs.append(stats["clipfrac"])
                if args.target_kl is not None and stats["approx_kl"] > args.target_kl:
                    break
            check_parameters(agent, iteration, last_checkpoint)

            # Generalisation: the test levels, every --eval-every updates and after the last.
            if iteration % args.eval_every == 0 or iteration == args.num_iterations:
                test_obs = evaluate_test_levels(agent, test_envs, test_obs, args, writer, global_step, autocast)

            sps = int((global_step - start_step) / (time.time() - start_time))
            log_update(
                writer,
                args,
                iteration,
                global_step,
                lr,
                sps,
                stats,
                clipfracs,
                value_sets,
                returns,
                recent_returns,
                bae_stats,
            )
            if args.capture_video and (iteration in (1, args.num_iterations) or iteration % args.video_every == 0):
                save_video(
                    run_path,
                    iteration,
                    ProcgenRenderEnv(args, args.seed + iteration),
                    video_policy(agent, args.seed, iteration, autocast),
                    args.seed + iteration,
                    args.video_max_steps,
                    tracking,
                    global_step,
                )
            if (
                stop_signal
                or iteration == args.num_iterations
                or (args.checkpoint_every and iteration % args.checkpoint_every == 0)
            ):
                state = training_state(
                    args, iteration, global_step, agent, optimizer, reward_normalizer, aug_generator, recent_returns
                )
                last_checkpoint = write_checkpoint(checkpoint_dir, iteration, state, writer)
            if stop_signal:
                print(f"stopped after update {iteration}; continue with --resume auto (checkpoint {last_checkpoint})")
                break
    finally:
        for sig, handler in previous_handlers.items():
            signal.signal(sig, handler)
        envs.close()
        test_envs.close()
        writer.close()
        if tracking is not None:
            tracking.finish()
    if args.save_model and not stop_signal:
        save_atomically({"args": vars(args), "agent": agent.state_dict()}, os.path.join(run_path, "model.pt"))
    print(f"TensorBoard logs: {run_path}")
    if stop_signal:
        sys.exit(128 + stop_signal[0])


if __name__ == "__main__":
    main()
