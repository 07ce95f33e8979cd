"""Advantage estimators for PPO: GAE and Bootstrap Advantage Estimation (BAE).

Pure torch functions over whole rollouts, no hidden state. Shapes use T for
rollout steps, N for parallel environments and M+1 for the value sets of BAE
(index 0: the un-augmented observations).

Episode convention (CleanRL's): ``dones[t] == 1`` means observation t is the
first of a new episode. Step t therefore bootstraps from V(s_{t+1}) with the
mask ``1 - dones[t+1]``, and the last step with ``1 - next_done``.
"""

import torch


def discounted_scan(deltas: torch.Tensor, discounts: torch.Tensor) -> torch.Tensor:
    """Solve ``y[t] = deltas[t] + discounts[t] * y[t+1]`` backwards from ``y[T] = 0``.

    deltas, discounts: [T, ...]. Returns y: [T, ...].

    A Hillis-Steele parallel scan over time: each element is the affine map
    ``x -> b + a x``; ceil(log2 T) rounds compose every map with the one
    ``offset`` steps later, so no Python loop runs over the T steps.
    """
    a, b = discounts, deltas
    horizon = deltas.shape[0]
    offset = 1
    while offset < horizon:
        b = torch.cat((b[:-offset] + a[:-offset] * b[offset:], b[-offset:]))
        a = torch.cat((a[:-offset] * a[offset:], a[-offset:]))
        offset *= 2
    return b


def _check_rollout(rewards, values, dones, next_value, next_done):
    if rewards.dim() != 2:
        raise ValueError(f"rewards must be [T, N], got shape {tuple(rewards.shape)}")
    if values.shape != rewards.shape or dones.shape != rewards.shape:
        raise ValueError(
            f"values {tuple(values.shape)} and dones {tuple(dones.shape)} must match rewards {tuple(rewards.shape)}"
        )
    if next_value.shape != rewards.shape[1:] or next_done.shape != rewards.shape[1:]:
        raise ValueError(
            f"next_value {tuple(next_value.shape)} and next_done {tuple(next_done.shape)} "
            f"must be [N] = {tuple(rewards.shape[1:])}"
        )


def gae(rewards, values, dones, next_value, next_done, gamma: float, gae_lambda: float):
    """Generalised Advantage Estimation (Schulman et al., 2016).

    rewards, values, dones: [T, N]; next_value, next_done: [N] (the observation
    after the rollout). Returns advantages [T, N] in the dtype of ``rewards``.
    """
    _check_rollout(rewards, values, dones, next_value, next_done)
    dtype = rewards.dtype
    not_done_next = 1.0 - torch.cat((dones[1:], next_done[None])).to(dtype)
    values_next = torch.cat((values[1:], next_value[None])).to(dtype)
    deltas = rewards + gamma * values_next * not_done_next - values.to(dtype)
    return discounted_scan(deltas, gamma * gae_lambda * not_done_next)


def bae(rewards, values, dones, next_value, next_done, gamma: float, gae_lambda: float):
    """Bootstrap Advantage Estimation (paper Eq. 3-5).

    values: [M+1, T, N] and next_value: [M+1, N], value estimates of the
    observations under M transformations (index 0: none); rewards, dones:
    [T, N]; next_done: [N]. Returns advantages [T, N].

    Eq. 4 averages the M+1 k-step estimates and Eq. 5 weights the k-step
    estimates as GAE does. Both are affine in the values, so the mean of the
    M+1 GAE estimates equals GAE on the per-state mean value.
    """
    if values.dim() != 3 or next_value.dim() != 2 or values.shape[0] != next_value.shape[0]:
        raise ValueError(
            f"values must be [M+1, T, N] and next_value [M+1, N], got "
            f"{tuple(values.shape)} and {tuple(next_value.shape)}"
        )
    return gae(rewards, values.mean(0), dones, next_value.mean(0), next_done, gamma, gae_lambda)


def advantages_and_targets(rewards, value_sets, dones, next_done, gamma: float, gae_lambda: float, value_target="mean"):
    """Advantages and value targets [T, N] (Algorithm 1, line 10) from value_sets [M+1, T+1, N]: the values of
    the clean observations first, then those of M augmented copies; M = 0 is GAE, bit for bit.

    value_target: ``mean`` = A + mean_i V_i, ``clean`` = A + V_0, ``original`` = A_GAE + mean_i V_i (the
    authors' code); all three are GAE's A + V_0 at M = 0.
    """
    values, next_values = value_sets[:, :-1], value_sets[:, -1]
    advantages = bae(rewards, values, dones, next_values, next_done, gamma, gae_lambda)
    if value_target == "clean":
        return advantages, advantages + values[0]
    if value_target == "original":
        return advantages, gae(rewards, values[0], dones, next_values[0], next_done, gamma, gae_lambda) + values.mean(0)
    return advantages, advantages + values.mean(0)


def bae_diagnostics(rewards, value_sets, dones, next_done, gamma: float, gae_lambda: float):
    """How far BAE moves one rollout's advantages from GAE's on the clean values (both before normalisation).

    Arguments as for ``advantages_and_targets``. Returns 0-dim tensors: ``value_gap``, the mean |V(f(s)) - V(s)|
    over the M copies; ``advantage_distance``, ||A_BAE - A_GAE|| / ||A_GAE|| (L2 over the rollout);
    ``advantage_correlation``, their Pearson correlation; ``advantage_sign_flips``, the share of steps whose
    two advantages differ in sign.
    """
    values, next_value = value_sets[:, :-1], value_sets[:, -1]
    a_gae = gae(rewards, values[0], dones, next_value[0], next_done, gamma, gae_lambda).reshape(-1)
    a_bae = bae(rewards, values, dones, next_value, next_done, gamma, gae_lambda).reshape(-1)
    centred = torch.stack((a_gae - a_gae.mean(), a_bae - a_bae.mean()))
    return {
        "value_gap": (values[1:] - values[0]).abs().mean(),
        "advantage_distance": (a_bae - a_gae).norm() / a_gae.norm(),
        "advantage_correlation": (centred[0] * centred[1]).sum() / centred.norm(dim=1).prod(),
        "advantage_sign_flips": (torch.sign(a_bae) != torch.sign(a_gae)).to(a_gae.dtype).mean(),
    }
