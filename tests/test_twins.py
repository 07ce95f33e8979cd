"""The two training scripts are single files by design, so code that means the same in both is
written twice; these tests fail when one copy changes and the other does not."""

import ast
import inspect
import os

import pytest

import ppo_continuous_bae
import ppo_procgen_bae
from conftest import ROOT

TWINS = (ppo_continuous_bae, ppo_procgen_bae)
# Top-level definitions both scripts have that must differ, each for its reason. Every other definition
# under the same name in both must be identical.
MUST_DIFFER = {
    "build_parser": "each script's flags and the paper's per-task defaults (the shared flags: the test below)",
    "parse_args": "each script's own checks across flags (environment ids, augmentation parameters, devices)",
    "training_state": "the continuous optimiser is Adam written out, with observation statistics and action noise;"
    " Procgen's is torch.optim.Adam with reward statistics only",
    "restore_training_state": "the same difference, restoring",
    "make_render_env": "DeepMind Control and PyBullet render through gymnasium; Procgen through its own env",
    "Agent": "an MLP with a Gaussian policy against the IMPALA CNN with a categorical one",
    "rollout_value_sets": "vectors are valued in one pass; images in chunks of --bae-chunk under bf16 autocast",
    "ppo_loss": "a Gaussian policy on a whole minibatch against a categorical one on an --update-chunk, autocast",
    "minibatch_step": "compiled loss, autograd.grad and Adam in one graph against accumulated chunked backward"
    " passes and fused Adam",
    "video_policy": "numpy actor on normalised observations against the CNN's logits",
    "main": "the two loops differ by their data (host numpy rollout against device tensors, test levels)",
}


def top_level_definitions(module):
    tree = ast.parse(open(os.path.join(ROOT, os.path.basename(module.__file__))).read())
    return {node.name for node in tree.body if isinstance(node, (ast.FunctionDef, ast.ClassDef))}


# Resumable arguments only one script has.
OWN_RESUMABLE = {ppo_continuous_bae: {"compile"}, ppo_procgen_bae: {"bae_chunk", "update_chunk"}}
SHARED = sorted(set.intersection(*map(top_level_definitions, TWINS)) - set(MUST_DIFFER))


def test_the_twins_share_most_of_their_plumbing():
    assert len(SHARED) >= 20 and set(MUST_DIFFER) <= set.intersection(*map(top_level_definitions, TWINS))


@pytest.mark.parametrize("name", SHARED)
def test_every_definition_both_scripts_have_is_identical(name):
    continuous, procgen = (inspect.getsource(getattr(module, name)) for module in TWINS)
    assert continuous == procgen, f"{name} differs between the two scripts (or add it to MUST_DIFFER, with its reason)"


@pytest.mark.parametrize("name", sorted(MUST_DIFFER))
def test_the_definitions_that_must_differ_do(name):
    continuous, procgen = (inspect.getsource(getattr(module, name)) for module in TWINS)
    assert continuous != procgen, f"{name} is identical in both scripts: take it off MUST_DIFFER"


def test_resumable_arguments_differ_only_by_each_scripts_own():
    continuous, procgen = (module.RESUMABLE_CHANGES - OWN_RESUMABLE[module] for module in TWINS)
    assert continuous == procgen
    for module in TWINS:
        assert OWN_RESUMABLE[module] <= module.RESUMABLE_CHANGES


def test_shared_flags_have_the_same_defaults_and_help():
    """Flags both scripts take mean the same in both, apart from the paper's per-task defaults."""
    per_task = {
        "env_id",
        "total_timesteps",
        "num_envs",
        "num_steps",
        "num_minibatches",
        "update_epochs",
        "learning_rate",
        "anneal_lr",
        "gamma",
        "ent_coef",
        "aug",
        "checkpoint_every",
        "num_threads",
        "exp_name",
        "bae_value_target",
        "aug_std",
        "cuda",  # the continuous script stays on the CPU unless asked: its CUDA path has never been run
        "seed",  # SEED_RANGE: procgen's seeds are C ints, numpy's below 2**32
    }
    actions = [{a.dest: a for a in module.build_parser()._actions} for module in TWINS]
    shared = (set(actions[0]) & set(actions[1])) - per_task - {"help"}
    assert len(shared) > 15
    for dest in sorted(shared):
        first, second = actions[0][dest], actions[1][dest]
        assert (first.default, first.help, type(first)) == (second.default, second.help, type(second)), dest
        assert getattr(first.type, "interval", first.type) == getattr(second.type, "interval", second.type), dest
