"""advantage.gae, advantage.bae and advantage.bae_diagnostics against plain reference computations."""

import numpy as np
import pytest
import torch

from advantage import bae, bae_diagnostics, discounted_scan, gae


def reference_gae(rewards, values, dones, next_value, next_done, gamma, lam):
    """The textbook backward loop (CleanRL's), one step and one env at a time."""
    T, N = rewards.shape
    adv = torch.zeros(T, N, dtype=torch.float64)
    for n in range(N):
        last = 0.0
        for t in reversed(range(T)):
            if t == T - 1:
                not_done, v_next = 1.0 - float(next_done[n]), float(next_value[n])
            else:
                not_done, v_next = 1.0 - float(dones[t + 1, n]), float(values[t + 1, n])
            delta = float(rewards[t, n]) + gamma * v_next * not_done - float(values[t, n])
            last = delta + gamma * lam * not_done * last
            adv[t, n] = last
    return adv


def rollout(T, N, M=None, seed=0, dtype=torch.float64):
    g = torch.Generator().manual_seed(seed)
    rewards = torch.randn(T, N, generator=g, dtype=dtype)
    vshape = (T, N) if M is None else (M + 1, T, N)
    values = torch.randn(vshape, generator=g, dtype=dtype)
    next_value = torch.randn(vshape[:-2] + (N,), generator=g, dtype=dtype)
    dones = (torch.rand(T, N, generator=g) < 0.1).to(dtype)
    dones[0, 0] = 1.0  # episode starts at t = 0 and t = T-1 are covered
    dones[-1, -1] = 1.0
    next_done = (torch.rand(N, generator=g) < 0.5).to(dtype)
    return rewards, values, dones, next_value, next_done


@pytest.mark.parametrize("T,N", [(1, 1), (1, 3), (2, 2), (7, 3), (64, 5), (256, 4), (1000, 2)])
@pytest.mark.parametrize("gamma,lam", [(0.99, 0.95), (0.999, 1.0), (0.9, 0.0)])
def test_gae_matches_reference_loop(T, N, gamma, lam):
    args = rollout(T, N, seed=T * 31 + N)
    expected = reference_gae(*args, gamma, lam)
    got = gae(*args, gamma, lam)
    assert got.shape == (T, N) and got.dtype == torch.float64
    torch.testing.assert_close(got, expected, rtol=0, atol=1e-9)


def test_gae_episode_boundaries_cut_the_recursion():
    # Two one-step episodes within T=2: each advantage is its own TD error.
    rewards = torch.tensor([[1.0], [2.0]], dtype=torch.float64)
    values = torch.tensor([[0.5], [0.25]], dtype=torch.float64)
    dones = torch.tensor([[0.0], [1.0]], dtype=torch.float64)
    adv = gae(
        rewards,
        values,
        dones,
        torch.tensor([3.0], dtype=torch.float64),
        torch.tensor([1.0], dtype=torch.float64),
        0.9,
        0.8,
    )
    torch.testing.assert_close(adv, torch.tensor([[0.5], [1.75]], dtype=torch.float64))


def test_gae_float32_close_to_float64_reference():
    args64 = rollout(256, 8, seed=3)
    expected = reference_gae(*args64, 0.99, 0.95)
    got = gae(*(a.float() for a in args64), 0.99, 0.95)
    assert got.dtype == torch.float32
    torch.testing.assert_close(got.double(), expected, rtol=1e-5, atol=1e-4)


@pytest.mark.parametrize("M", [1, 2, 4])
def test_bae_is_mean_of_per_augmentation_gae(M):
    rewards, values, dones, next_value, next_done = rollout(50, 6, M=M, seed=M)
    per_aug = torch.stack(
        [reference_gae(rewards, values[i], dones, next_value[i], next_done, 0.99, 0.95) for i in range(M + 1)]
    )
    got = bae(rewards, values, dones, next_value, next_done, 0.99, 0.95)
    torch.testing.assert_close(got, per_aug.mean(0), rtol=0, atol=1e-9)


def test_bae_with_identical_value_sets_equals_gae():
    rewards, values, dones, next_value, next_done = rollout(40, 3, seed=9)
    got = bae(rewards, values.expand(3, -1, -1), dones, next_value.expand(3, -1), next_done, 0.99, 0.95)
    torch.testing.assert_close(got, gae(rewards, values, dones, next_value, next_done, 0.99, 0.95), rtol=0, atol=1e-12)


def test_bae_differs_from_clean_gae_when_augmented_values_differ():
    rewards, values, dones, next_value, next_done = rollout(20, 2, M=1, seed=5)
    clean = gae(rewards, values[0], dones, next_value[0], next_done, 0.99, 0.95)
    assert not torch.allclose(bae(rewards, values, dones, next_value, next_done, 0.99, 0.95), clean)


@pytest.mark.parametrize("M", [1, 4])
def test_bae_diagnostics_match_a_direct_computation(M):
    rewards, values, dones, next_value, next_done = rollout(60, 4, M=M, seed=20 + M)
    a_gae = reference_gae(rewards, values[0], dones, next_value[0], next_done, 0.99, 0.95).numpy().ravel()
    a_bae = np.mean(
        [reference_gae(rewards, values[i], dones, next_value[i], next_done, 0.99, 0.95).numpy() for i in range(M + 1)],
        axis=0,
    ).ravel()
    value_sets = torch.cat((values, next_value[:, None]), 1)  # [M+1, T+1, N]
    got = {k: v.item() for k, v in bae_diagnostics(rewards, value_sets, dones, next_done, 0.99, 0.95).items()}
    assert got["value_gap"] == pytest.approx(np.abs(values[1:].numpy() - values[0].numpy()).mean(), rel=1e-12)
    assert got["advantage_distance"] == pytest.approx(np.linalg.norm(a_bae - a_gae) / np.linalg.norm(a_gae), rel=1e-9)
    assert got["advantage_correlation"] == pytest.approx(np.corrcoef(a_gae, a_bae)[0, 1], rel=1e-9)
    assert got["advantage_sign_flips"] == pytest.approx(np.mean(np.sign(a_gae) != np.sign(a_bae)), abs=1e-12)
    assert 0 < got["advantage_sign_flips"] < 1 and got["advantage_distance"] > 0.05


def test_bae_diagnostics_of_identical_copies_show_no_change():
    rewards, values, dones, next_value, next_done = rollout(30, 3, seed=4)
    value_sets = torch.cat((values, next_value[None]))[None].expand(2, -1, -1)  # two identical sets [2, T+1, N]
    stats = bae_diagnostics(rewards, value_sets, dones, next_done, 0.99, 0.95)
    assert stats["value_gap"] == 0 and stats["advantage_distance"] == 0 and stats["advantage_sign_flips"] == 0
    assert stats["advantage_correlation"].item() == pytest.approx(1.0, abs=1e-12)


def test_discounted_scan_matches_loop():
    g = torch.Generator().manual_seed(0)
    deltas, discounts = (
        torch.randn(33, 4, generator=g, dtype=torch.float64),
        torch.rand(33, 4, generator=g, dtype=torch.float64),
    )
    expected, running = torch.zeros_like(deltas), torch.zeros(4, dtype=torch.float64)
    for t in reversed(range(33)):
        running = deltas[t] + discounts[t] * running
        expected[t] = running
    torch.testing.assert_close(discounted_scan(deltas, discounts), expected, rtol=0, atol=1e-12)


def test_shape_errors_are_clear():
    rewards, values, dones, next_value, next_done = rollout(5, 2)
    with pytest.raises(ValueError, match="next_value"):
        gae(rewards, values, dones, next_value[:1], next_done, 0.99, 0.95)
    with pytest.raises(ValueError, match=r"\[M\+1, T, N\]"):
        bae(rewards, values, dones, next_value, next_done, 0.99, 0.95)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_gae_on_cuda_matches_cpu():
    args = rollout(128, 16, seed=1)
    expected = gae(*args, 0.99, 0.95)
    torch.testing.assert_close(gae(*(a.cuda() for a in args), 0.99, 0.95).cpu(), expected, rtol=0, atol=1e-9)
