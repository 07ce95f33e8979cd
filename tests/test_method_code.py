"""The [method] code of both scripts on small inputs, against direct computations: advantages and value targets
(advantage.advantages_and_targets) for GAE and every BAE value target, the values of BAE's augmented copies
(rollout_value_sets) and Procgen's DrAC regularisers (ppo_loss)."""

import pytest
import torch
from torch.distributions import Categorical

import augmentations
import ppo_continuous_bae
import ppo_procgen_bae
from advantage import advantages_and_targets, gae
from test_advantage import reference_gae

T, N, M, GAMMA, LAM = 6, 3, 2, 0.9, 0.8


def small_rollout(seed=0):
    g = torch.Generator().manual_seed(seed)
    rewards = torch.randn(T, N, generator=g, dtype=torch.float64)
    value_sets = torch.randn(M + 1, T + 1, N, generator=g, dtype=torch.float64)  # the clean values first
    dones = (torch.rand(T, N, generator=g) < 0.3).to(torch.float64)
    last_done = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)
    return rewards, value_sets, dones, last_done


def script_args(module, *flags):
    return module.parse_args([*flags, "--gamma", str(GAMMA), "--gae-lambda", str(LAM)])


@pytest.mark.parametrize("target", ["mean", "clean", "original"])
def test_advantages_and_value_targets_are_the_papers_formulas(target):
    """BAE (Eq. 3-5): A = mean_i GAE(V_i) over the clean values and the M augmented ones; targets mean:
    A + mean_i V_i, clean: A + V_0, original: GAE(V_0) + mean_i V_i. GAE (one value set): A = GAE(V_0), A + V_0."""
    rewards, value_sets, dones, last_done = small_rollout()

    def gae_of(values):  # one value set [T+1, N] through the textbook loop
        return reference_gae(rewards, values[:-1], dones, values[-1], last_done, GAMMA, LAM)

    clean_gae, mean_values = gae_of(value_sets[0]), value_sets[:, :-1].mean(0)
    bae = torch.stack([gae_of(values) for values in value_sets]).mean(0)
    expected = {
        "mean": (bae, bae + mean_values),
        "clean": (bae, bae + value_sets[0, :-1]),
        "original": (bae, clean_gae + mean_values),
    }[target]
    got = advantages_and_targets(rewards, value_sets, dones, last_done, GAMMA, LAM, target)
    for value, want in zip(got, expected):
        torch.testing.assert_close(value, want, rtol=1e-12, atol=1e-12)
        assert value.shape == (T, N)
    advantages, returns = advantages_and_targets(rewards, value_sets[:1], dones, last_done, GAMMA, LAM, target)
    gae_advantages = gae(rewards, value_sets[0, :-1], dones, value_sets[0, -1], last_done, GAMMA, LAM)
    assert torch.equal(advantages, gae_advantages) and torch.equal(returns, gae_advantages + value_sets[0, :-1])
    torch.testing.assert_close(advantages, clean_gae, rtol=1e-12, atol=1e-12)


def test_continuous_bae_values_the_clean_rollout_and_m_augmented_copies():
    torch.manual_seed(0)
    agent, clean = ppo_continuous_bae.Agent(5, 2), torch.randn(T + 1, N, 5)
    args = script_args(ppo_continuous_bae, "--method", "bae", "--bae-num-augs", str(M))
    with torch.no_grad():
        doubled = ppo_continuous_bae.rollout_value_sets(agent, clean, args, lambda x, g: 2 * x, None)
        assert doubled.shape == (M + 1, T + 1, N)
        torch.testing.assert_close(doubled[0], agent.get_value(clean))
        for copy in doubled[1:]:
            torch.testing.assert_close(copy, agent.get_value(2 * clean))
        scale = augmentations.make("amplitude_scale", "vector")
        scaled = ppo_continuous_bae.rollout_value_sets(agent, clean, args, scale, torch.Generator().manual_seed(1))
        assert not torch.equal(scaled[1], scaled[2])  # each copy draws its own scaling
        gae_args = script_args(ppo_continuous_bae, "--method", "gae")
        only_clean = ppo_continuous_bae.rollout_value_sets(agent, clean, gae_args, scale, None)
        torch.testing.assert_close(only_clean, agent.get_value(clean)[None])


def test_procgen_bae_values_in_chunks_are_the_values_of_the_whole_rollout():
    torch.manual_seed(0)
    agent = ppo_procgen_bae.Agent(15)
    obs = torch.randint(0, 256, (T + 1, N, 64, 64, 3), dtype=torch.uint8)
    no_autocast = lambda: torch.autocast("cpu", enabled=False)  # noqa: E731
    mirrored = lambda images, g: images.flip(2)  # noqa: E731
    with torch.no_grad():
        values = agent(obs.reshape(-1, 64, 64, 3))[1].reshape(T + 1, N)
        sets = {}
        for chunk in (5, 64):  # 5 does not divide the 21 images
            args = script_args(ppo_procgen_bae, "--method", "bae", "--bae-num-augs", str(M), "--bae-chunk", str(chunk))
            sets[chunk] = ppo_procgen_bae.rollout_value_sets(
                agent, obs, values[:-1], values[-1], args, mirrored, None, no_autocast
            )
        mirrored_values = agent(obs.reshape(-1, 64, 64, 3).flip(2))[1].reshape(T + 1, N)
    assert sets[5].shape == (M + 1, T + 1, N)
    torch.testing.assert_close(sets[5], sets[64], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(sets[5][0], values)
    for copy in sets[5][1:]:
        torch.testing.assert_close(copy, mirrored_values, rtol=1e-5, atol=1e-6)


def test_procgen_drac_regularisers_are_the_papers_terms():
    """G_pi = -log pi(a'|f(s)) with a' ~ pi(.|s), G_V = 0.5 (V(f(s)) - V(s))^2, added with weight --drac-coef."""
    torch.manual_seed(0)
    args = ppo_procgen_bae.parse_args(["--method", "drac", "--drac-coef", "0.3"])
    agent, B = ppo_procgen_bae.Agent(15), 8
    obs = torch.randint(0, 256, (B, 64, 64, 3), dtype=torch.uint8)
    with torch.no_grad():
        logits, values = agent(obs)
    mb = {
        "obs": obs,
        "actions": torch.randint(0, 15, (B,)),
        "logprobs": Categorical(logits=logits).log_prob(torch.randint(0, 15, (B,))),
        "advantages": torch.randn(B),
        "returns": torch.randn(B),
        "values": values + 0.1 * torch.randn(B),
    }
    augment, no_autocast = augmentations.make("cutout_color", "image"), lambda: torch.autocast("cpu", enabled=False)
    torch.manual_seed(1)  # a' is drawn from torch's global generator
    loss, stats = ppo_procgen_bae.ppo_loss(agent, mb, args, augment, torch.Generator().manual_seed(2), no_autocast)
    with torch.no_grad():
        torch.manual_seed(1)
        sampled = Categorical(logits=logits).sample()
        aug_logits, aug_values = agent(augment(obs, torch.Generator().manual_seed(2)))
        policy_reg = -Categorical(logits=aug_logits).log_prob(sampled).mean()
        value_reg = 0.5 * ((aug_values - values) ** 2).mean()
    torch.testing.assert_close(stats["drac_policy_reg"], policy_reg)
    torch.testing.assert_close(stats["drac_value_reg"], value_reg)
    ppo_part = stats["policy_loss"] - args.ent_coef * stats["entropy"] + args.vf_coef * stats["value_loss"]
    torch.testing.assert_close(loss, ppo_part + 0.3 * (policy_reg + value_reg))
    assert policy_reg > 0 and value_reg > 0
