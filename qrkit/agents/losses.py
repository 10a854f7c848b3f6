"""Loss and target math of QR-D3QN (paper Sec. II.C, III.C), as pure functions on tensors.

Follows Dopamine's `quantile_agent.py` and sb3-contrib's `quantile_huber_loss`: the quantile Huber
loss sums over the current quantiles i and averages over the target samples j, per transition. The
caller multiplies the per-transition loss by prioritized-replay weights (eq. 9) and averages.

The fractions τ that the current quantiles estimate are an argument, as in Dopamine: QR-DQN passes
its fixed midpoints (`quantile_midpoints`); an algorithm that samples τ (IQN) or learns it (FQF)
passes its own.

Shapes: B batch, A actions, N current quantiles, N' target samples (N' = N for QR-DQN).
"""

from __future__ import annotations

import torch
from torch import Tensor

from qrkit.agents.networks import q_values


def quantile_midpoints(n: int, *, dtype: torch.dtype = torch.float32,
                       device: torch.device | str | None = None) -> Tensor:
    """τ̂_i = (τ_{i-1} + τ_i) / 2 = (2i + 1) / (2n), i = 0 … n-1: the quantile each output regresses."""
    if n < 1:
        raise ValueError(f"n must be at least 1, got {n}")
    i = torch.arange(n, dtype=dtype, device=device)  # (n,)
    return (2 * i + 1) / (2 * n)  # (n,)


def huber(u: Tensor, kappa: float = 1.0) -> Tensor:
    """L_κ(u) of eq. 8, elementwise: u²/2 inside [-κ, κ], κ(|u| - κ/2) outside."""
    abs_u = u.abs()
    return torch.where(abs_u <= kappa, 0.5 * u.pow(2), kappa * (abs_u - 0.5 * kappa))


def quantile_huber_loss(current: Tensor, target: Tensor, tau: Tensor, kappa: float = 1.0) -> Tensor:
    """Quantile Huber loss per transition (eqs. 7, 8), shape (B,).

    current: (B, N) quantile values of the taken action, θ_i(s, a).
    target: (B, N') samples of the target distribution (detached here: no gradient reaches it).
    tau: (N,) or (B, N) the fractions τ_i that current's values estimate, shared by the batch or
        one row per transition (QR-DQN: the midpoints τ̂_i, `quantile_midpoints(N)`).
    kappa: Huber threshold κ ≥ 0; κ = 0 is the plain quantile-regression loss (the κ → 0 limit
        of L_κ / κ, i.e. |u| weighted by |τ - 1{u < 0}|).

    ρ_ij = |τ_i - 1{u_ij < 0}| · L_κ(u_ij) / κ with u_ij = target_j - current_i; the loss is
    Σ_i mean_j ρ_ij.
    """
    if kappa < 0:
        raise ValueError(f"kappa must be >= 0, got {kappa}")
    if current.dim() != 2 or target.dim() != 2 or current.shape[0] != target.shape[0]:
        raise ValueError(f"expected current (B, N) and target (B, N'), got {tuple(current.shape)}, "
                         f"{tuple(target.shape)}")
    if tau.shape not in (current.shape[1:], current.shape):
        raise ValueError(f"expected tau (N,) or (B, N) for current {tuple(current.shape)}, got {tuple(tau.shape)}")
    target = target.detach()
    tau = tau.expand_as(current)  # (B, N)
    u = target[:, None, :] - current[:, :, None]  # (B, N, N'): every pair, "traverse and subtract"
    if kappa == 0:
        elementwise = u.abs()  # (B, N, N'): κ → 0 limit of L_κ(u) / κ
    else:
        elementwise = huber(u, kappa) / kappa  # (B, N, N'), eq. 8 (scaled by 1/κ as in QR-DQN)
    # Weight τ where the target lies above the quantile, 1 - τ below (eq. 7). The indicator
    # carries no gradient.
    weight = (tau[:, :, None] - (u.detach() < 0).to(u.dtype)).abs()  # (B, N, N')
    return (weight * elementwise).sum(dim=1).mean(dim=1)  # (B,): sum over i, mean over j


def huber_td_loss(current: Tensor, target: Tensor, kappa: float = 1.0) -> Tensor:
    """Huber TD loss for the expectation-only variants (DQN … D3QN), shape (B,).

    current: (B,) Q(s, a); target: (B,) TD target (detached here). Returns L_κ(target - current)
    (eq. 8), the loss Dopamine's DQN uses; equal to `torch.nn.functional.huber_loss(delta=kappa)`.
    Note quantile_huber_loss with N = N' = 1 gives L_κ / (2κ) (weight τ̂ = 1/2 and the 1/κ scale).
    """
    if current.shape != target.shape or current.dim() != 1:
        raise ValueError(
            f"expected current and target (B,), got {tuple(current.shape)}, {tuple(target.shape)}"
        )
    return huber(target.detach() - current, kappa)  # (B,)


def chosen(z: Tensor, actions: Tensor) -> Tensor:
    """Quantiles of one action per row: z (B, A, N), actions (B,) -> (B, N)."""
    index = actions.long().view(-1, 1, 1).expand(-1, 1, z.shape[2])  # (B, 1, N)
    return z.gather(1, index).squeeze(1)  # (B, N)


def select_next_actions(online_next_z: Tensor, target_next_z: Tensor, double: bool) -> Tensor:
    """a* at s′, shape (B,) long.

    double=True (Double DQN, eq. 5): a* = argmax_a mean_τ Z_online(s′, a), evaluated later with the
    target network. double=False (DQN / QR-DQN): a* = argmax_a mean_τ Z_target(s′, a).
    online_next_z, target_next_z: (B, A, N). Ties go to the lowest action id.
    """
    z = online_next_z if double else target_next_z  # (B, A, N)
    return q_values(z.detach()).argmax(dim=1)  # (B,)


def distributional_target(
    reward: Tensor, terminated: Tensor, gamma: float, target_next_z: Tensor, next_actions: Tensor
) -> Tensor:
    """T Z = r + γ (1 - terminated) Z_target(s′, a*), shape (B, N) (the distributional Bellman target).

    reward: (B,); terminated: (B,) bool or 0/1 — true terminations only: a time-limit truncation
    still bootstraps, so the caller must not pass it here. target_next_z: (B, A, N) from the target
    network; next_actions: (B,) from `select_next_actions`. The result is detached. With N = 1 it is
    the ordinary TD target (squeeze the last axis).
    """
    next_z = chosen(target_next_z.detach(), next_actions)  # (B, N)
    bootstrap = 1.0 - terminated.to(next_z.dtype)  # (B,)
    return reward.to(next_z.dtype)[:, None] + gamma * bootstrap[:, None] * next_z  # (B, N)



# -- offline objectives ------------------------------------------------------------------------
# Learning from logs alone, the TD target bootstraps from actions the data never took, whose estimates nothing
# corrects: they climb, and the greedy policy follows them (Kumar et al. 2020). CQL adds the term below to the TD
# loss, behaviour cloning trains on it alone; per transition, so PER's importance weights apply to it as to the
# TD loss and the batch mean estimates it over the dataset.


def logged_action_cross_entropy(q: Tensor, actions: Tensor) -> Tensor:
    """logsumexp_a Q(s, a) − Q(s, a_data) per transition, shape (B,): the cross-entropy of the logged actions
    under softmax(Q(s, ·)).

    q: (B, A) the online network's Q(s, ·), the mean of the quantiles (`networks.q_values`); actions: (B,) the
    logged actions. Two objectives in one: CQL(H)'s regulariser (Kumar et al. 2020, eq. 4 with the entropy
    regulariser; α times it beside the TD loss), which pushes Q down on every action by its softmax weight and
    up on the logged one, so that actions the data never took are not valued above the data's; and, alone,
    behaviour cloning on the agent's own network, whose greedy action is then the most likely logged one.
    It is > 0, and tends to 0 only as the logged action's Q rises above every other's without bound.
    """
    if q.dim() != 2 or actions.shape != q.shape[:1]:
        raise ValueError(f"expected q (B, A) and actions (B,), got {tuple(q.shape)}, {tuple(actions.shape)}")
    return torch.logsumexp(q, dim=1) - q.gather(1, actions.long()[:, None])[:, 0]  # (B,)
