"""The two training scripts are single files by design, so code that means the same in both is
written twice; these tests fail when one copy changes and the other does not."""

import inspect
import os

import pytest

import ppo_continuous_bae
import ppo_procgen_bae
from conftest import ROOT

TWINS = (ppo_continuous_bae, ppo_procgen_bae)
# Functions and classes both scripts must define identically.
SHARED_DEFINITIONS = ["OneLineErrorParser", "usage_error", "CheckpointError", "git_commit", "save_atomically",
                      "load_checkpoint", "argument_conflicts", "find_checkpoint", "start_tracking",
                      "record_episode"]
# Blocks inside main(), from the line that starts with the marker to the next blank or dedented line.
SHARED_BLOCKS = ["    def request_stop(signum, frame):", "    # On resume, TensorBoard drops", "        if checkpoint[\"args\"].get(\"git_commit\")",
                 "            if stop_signal or iteration == args.num_iterations"]
# Resumable arguments only one script has.
OWN_RESUMABLE = {ppo_continuous_bae: {"compile"}, ppo_procgen_bae: {"bae_chunk", "update_chunk"}}


def block(module, marker):
    lines = open(os.path.join(ROOT, os.path.basename(module.__file__))).read().splitlines()
    starts = [i for i, line in enumerate(lines) if line.startswith(marker)]
    assert len(starts) == 1, f"{module.__name__}: {len(starts)} blocks start with {marker!r}"
    indent = len(marker) - len(marker.lstrip())
    end = next((i for i in range(starts[0] + 1, len(lines))
                if not lines[i].strip() or len(lines[i]) - len(lines[i].lstrip()) < indent), len(lines))
    assert end - starts[0] >= 3, f"{module.__name__}: the block at {marker!r} has {end - starts[0]} lines"
    return "\n".join(lines[starts[0]:end])


@pytest.mark.parametrize("name", SHARED_DEFINITIONS)
def test_shared_definitions_are_identical(name):
    continuous, procgen = (inspect.getsource(getattr(module, name)) for module in TWINS)
    assert continuous == procgen, f"{name} differs between the two scripts"


@pytest.mark.parametrize("marker", SHARED_BLOCKS)
def test_shared_blocks_of_main_are_identical(marker):
    continuous, procgen = (block(module, marker) for module in TWINS)
    assert continuous == procgen, f"the block at {marker.strip()!r} differs between the two scripts"


def test_resumable_arguments_differ_only_by_each_scripts_own():
    continuous, procgen = (module.RESUMABLE_CHANGES - OWN_RESUMABLE[module] for module in TWINS)
    assert continuous == procgen
    for module in TWINS:
        assert OWN_RESUMABLE[module] <= module.RESUMABLE_CHANGES


def test_shared_flags_have_the_same_defaults_and_help():
    """Flags both scripts take mean the same in both, apart from the paper's per-task defaults."""
    per_task = {"env_id", "total_timesteps", "num_envs", "num_steps", "num_minibatches", "update_epochs",
                "learning_rate", "anneal_lr", "gamma", "ent_coef", "aug", "checkpoint_every", "num_threads",
                "exp_name", "bae_value_target", "aug_std"}
    actions = [{a.dest: a for a in parser_of(module)._actions} for module in TWINS]
    shared = (set(actions[0]) & set(actions[1])) - per_task - {"help"}
    assert len(shared) > 15
    for dest in sorted(shared):
        first, second = actions[0][dest], actions[1][dest]
        assert (first.default, first.help, type(first)) == (second.default, second.help, type(second)), dest


def parser_of(module):
    """The script's ArgumentParser, captured as parse_args builds it."""
    captured = {}
    original = module.OneLineErrorParser.parse_args

    def capture(self, *args, **kwargs):
        captured["parser"] = self
        return original(self, *args, **kwargs)

    module.OneLineErrorParser.parse_args = capture
    try:
        module.parse_args([])
    finally:
        module.OneLineErrorParser.parse_args = original
    return captured["parser"]
