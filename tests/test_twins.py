"""The two training scripts are single files by design, so code that means the same in both is
written twice; these tests fail when one copy changes and the other does not."""

import ast
import os

import pytest

import ppo_continuous_bae
import ppo_procgen_bae
from conftest import ROOT

TWINS = (ppo_continuous_bae, ppo_procgen_bae)
# Top-level definitions and module constants both scripts have that may differ, each for its reason. Every
# other one under the same name in both must be identical, to the character.
MUST_DIFFER = {
    "PROG": "each script's own name, in its error lines",
    "AUG_KIND": "vector against image observations",
    "METHOD_AUG_DEFAULTS": "the paper's BAE range for amplitude_scale; Procgen's methods share cutout_color's own",
    "RETURN_WINDOW": "CleanRL's windows: 20 episodes of continuous control, 100 of Procgen's short ones",
    "RETURN_DECIMALS": "continuous returns are in the hundreds, Procgen's in units",
    "RESUMED_EPISODES": "a simulator's state cannot be saved through gymnasium; procgen saves each game's",
    "SEED_RANGE": "procgen's seeds are C ints, numpy's below 2**32",
    "TEST_SEED_OFFSET": "Procgen's test levels are seeded apart from the training ones; continuous control has none",
    "OWN_RESUMABLE": "each script's own speed flags (torch.compile; the CNN's chunks and precision)",
    "build_parser": "each script's flags and the paper's per-task defaults (the shared flags: the test below)",
    "parse_args": "the continuous script's environments come from gymnasium's registry, Procgen's are a choice",
    "make_render_env": "DeepMind Control and PyBullet render through gymnasium; Procgen through its own env",
    "Agent": "an MLP with a Gaussian policy against the IMPALA CNN with a categorical one",
    "rollout_value_sets": "vectors are valued in one pass; images in chunks of --bae-chunk under bf16 autocast",
    "ppo_loss": "a Gaussian policy on a whole minibatch against a categorical one on an --update-chunk, autocast",
    "minibatch_step": "compiled loss, autograd.grad and Adam in one graph against accumulated chunked backward"
    " passes and fused Adam",
    "main": "the two loops differ by their data (host numpy rollout against device tensors, test levels)",
}


def definitions(module):
    """{name: source} of the module's top-level functions, classes and assigned constants."""
    source = open(os.path.join(ROOT, os.path.basename(module.__file__))).read()
    found = {}
    for node in ast.parse(source).body:
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            names = [node.name]
        elif isinstance(node, ast.Assign):
            names = [n.id for t in node.targets for n in ast.walk(t) if isinstance(n, ast.Name)]
        else:
            continue
        for name in names:
            found[name] = ast.get_source_segment(source, node)
    return found


SOURCES = [definitions(module) for module in TWINS]
BOTH = set(SOURCES[0]) & set(SOURCES[1])
SHARED = sorted(BOTH - set(MUST_DIFFER))


def test_every_exemption_names_a_definition_both_scripts_have():
    assert set(MUST_DIFFER) <= BOTH, sorted(set(MUST_DIFFER) - BOTH)


@pytest.mark.parametrize("name", SHARED)
def test_every_definition_and_constant_both_scripts_have_is_identical(name):
    continuous, procgen = (sources[name] for sources in SOURCES)
    assert continuous == procgen, f"{name} differs between the two scripts (or add it to MUST_DIFFER, with its reason)"


def test_each_scripts_own_resumable_arguments_are_flags_of_that_script_only():
    """RESUMABLE_CHANGES is shared source (above); what a resume may change besides is each script's own flags."""
    flags = [{a.dest for a in module.build_parser()._actions} for module in TWINS]
    for module, own, other in ((TWINS[0], flags[0], flags[1]), (TWINS[1], flags[1], flags[0])):
        assert module.OWN_RESUMABLE <= own - other, module.__name__


def test_shared_flags_have_the_same_defaults_and_help():
    """Flags both scripts take mean the same in both, apart from the paper's per-task defaults."""
    per_task = {
        "env_id",  # a gymnasium id against a Procgen game
        "total_timesteps",  # the paper's budgets: 2M steps of continuous control, 25M of Procgen
        *("num_envs", "num_steps", "num_minibatches", "update_epochs", "learning_rate", "anneal_lr", "gamma"),
        "ent_coef",  # with the line above: the paper's PPO settings per task
        "aug",  # amplitude_scale against cutout_color
        "checkpoint_every",  # Procgen's updates are longer
        "num_threads",  # one thread suits a 64-64 MLP; the CNN takes torch's choice
        "exp_name",  # each script's name
        "cuda",  # the continuous script stays on the CPU unless asked: its CUDA path has never been run
        "seed",  # SEED_RANGE: procgen's seeds are C ints, numpy's below 2**32
    }
    actions = [{a.dest: a for a in module.build_parser()._actions} for module in TWINS]
    shared = (set(actions[0]) & set(actions[1])) - {"help"}
    assert set(per_task) <= shared
    for dest in sorted(shared - set(per_task)):
        first, second = actions[0][dest], actions[1][dest]
        assert (first.default, first.help, type(first)) == (second.default, second.help, type(second)), dest
        assert getattr(first.type, "interval", first.type) == getattr(second.type, "interval", second.type), dest
