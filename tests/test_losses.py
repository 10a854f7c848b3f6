"""Quantile Huber loss against closed forms and a naive loop; targets on hand-set tensors; a tiny MDP."""

from __future__ import annotations

import math

import pytest
import torch

from qrkit.agents.losses import (
    chosen,
    distributional_target,
    huber,
    huber_td_loss,
    logged_action_cross_entropy,
    quantile_huber_loss,
    quantile_midpoints,
    select_next_actions,
)


def t(*rows) -> torch.Tensor:
    return torch.tensor(rows, dtype=torch.float32)


# -- midpoints and Huber ----------------------------------------------------------------------


def test_quantile_midpoints():
    torch.testing.assert_close(quantile_midpoints(1), t(0.5))
    torch.testing.assert_close(quantile_midpoints(4), t(0.125, 0.375, 0.625, 0.875))
    tau = quantile_midpoints(30)
    assert tau.shape == (30,)
    torch.testing.assert_close(tau[0], torch.tensor(1 / 60))
    torch.testing.assert_close(tau.mean(), torch.tensor(0.5))
    with pytest.raises(ValueError):
        quantile_midpoints(0)


def test_huber_both_branches():
    u = t(-3.0, -1.0, -0.5, 0.0, 0.5, 1.0, 3.0)
    # κ = 1: u²/2 for |u| <= 1, |u| - 1/2 beyond.
    torch.testing.assert_close(huber(u, 1.0), t(2.5, 0.5, 0.125, 0.0, 0.125, 0.5, 2.5))
    # κ = 2: everything but ±3 is quadratic; 2 (3 - 1) = 4.
    torch.testing.assert_close(huber(u, 2.0), t(4.0, 0.5, 0.125, 0.0, 0.125, 0.5, 4.0))


# -- quantile Huber loss: closed forms --------------------------------------------------------


def test_two_quantiles_by_hand():
    # τ̂ = (0.25, 0.75). u_ij = target_j - current_i:
    #   i = 0: u = 0.5 - 0 = +0.5 (both j), weight |0.25 - 0| = 0.25, L_1(0.5) = 0.125 -> 0.03125
    #   i = 1: u = 0.5 - 1 = -0.5 (both j), weight |0.75 - 1| = 0.25, L_1(-0.5) = 0.125 -> 0.03125
    # sum over i = 0.0625 for each j; mean over the two j = 0.0625; / κ = 1 leaves 0.0625.
    loss = quantile_huber_loss(t([0.0, 1.0]), t([0.5, 0.5]), quantile_midpoints(2), kappa=1.0)
    assert loss.shape == (1,)
    torch.testing.assert_close(loss, t(0.0625))


def test_linear_branch_beyond_kappa():
    # N = 1, τ̂ = 0.5, u = 3 - 0 = 3.
    # κ = 1: L = 1 (3 - 0.5) = 2.5, weight 0.5 -> 1.25, / 1 -> 1.25.
    # κ = 2: L = 2 (3 - 1) = 4, weight 0.5 -> 2, / 2 -> 1.0.
    half = quantile_midpoints(1)
    torch.testing.assert_close(quantile_huber_loss(t([0.0]), t([3.0]), half, kappa=1.0), t(1.25))
    torch.testing.assert_close(quantile_huber_loss(t([0.0]), t([3.0]), half, kappa=2.0), t(1.0))
    # κ = 0: plain quantile loss, weight 0.5 × |u| = 1.5.
    torch.testing.assert_close(quantile_huber_loss(t([0.0]), t([3.0]), half, kappa=0.0), t(1.5))
    with pytest.raises(ValueError):
        quantile_huber_loss(t([0.0]), t([3.0]), half, kappa=-1.0)


def test_asymmetric_weights_values():
    # τ̂ = (0.25, 0.75), a single target sample 1, L_1(±1) = 0.5.
    # Ordered quantiles (0, 2): u = (+1, -1); weights τ̂_0 = 0.25 and 1 - τ̂_1 = 0.25 -> 0.25.
    # Crossed quantiles (2, 0): u = (-1, +1); weights 1 - τ̂_0 = 0.75 and τ̂_1 = 0.75 -> 0.75.
    tau = quantile_midpoints(2)
    torch.testing.assert_close(quantile_huber_loss(t([0.0, 2.0]), t([1.0]), tau), t(0.25))
    torch.testing.assert_close(quantile_huber_loss(t([2.0, 0.0]), t([1.0]), tau), t(0.75))


def test_asymmetric_weights_gradients():
    # τ̂ = (1/8, 3/8, 5/8, 7/8); target 1; current (0, 0, 2, 2): u = (1, 1, -1, -1), all quadratic.
    # ∂ρ_i/∂current_i = -w_i · u_i with w = τ̂ for u >= 0 and 1 - τ̂ for u < 0:
    #   (-1/8, -3/8, +(1 - 5/8), +(1 - 7/8)) = (-0.125, -0.375, 0.375, 0.125).
    current = t([0.0, 0.0, 2.0, 2.0]).requires_grad_()
    quantile_huber_loss(current, t([1.0]), quantile_midpoints(4)).sum().backward()
    torch.testing.assert_close(current.grad, t([-0.125, -0.375, 0.375, 0.125]))


def naive_loss(current, target, kappa):
    batch, n = current.shape
    out = []
    for b in range(batch):
        total = 0.0
        for i in range(n):
            tau = (2 * i + 1) / (2 * n)
            for j in range(target.shape[1]):
                u = float(target[b, j] - current[b, i])
                h = 0.5 * u * u if abs(u) <= kappa else kappa * (abs(u) - 0.5 * kappa)
                total += abs(tau - (1.0 if u < 0 else 0.0)) * h / kappa / target.shape[1]
        out.append(total)
    return torch.tensor(out, dtype=torch.float64)


@pytest.mark.parametrize("kappa", [1.0, 0.7])
def test_sum_over_i_mean_over_j_against_naive_loop(kappa):
    generator = torch.Generator().manual_seed(3)
    current = 2 * torch.randn(3, 5, generator=generator, dtype=torch.float64)
    target = 2 * torch.randn(3, 7, generator=generator, dtype=torch.float64)  # N' != N on purpose
    loss = quantile_huber_loss(current, target, quantile_midpoints(5, dtype=torch.float64), kappa=kappa)
    assert loss.shape == (3,)
    torch.testing.assert_close(loss, naive_loss(current, target, kappa))


def test_tau_is_the_callers():
    # One quantile at τ = 0.9, u = 3 - 0 = 3 > 0: weight τ = 0.9, L_1(3) = 2.5 -> 2.25; the target
    # below it instead (u = -3): weight 1 - τ = 0.1 -> 0.25.
    torch.testing.assert_close(quantile_huber_loss(t([0.0]), t([3.0]), t(0.9)), t(2.25))
    torch.testing.assert_close(quantile_huber_loss(t([0.0]), t([-3.0]), t(0.9)), t(0.25))
    # One row of τ per transition (as IQN samples them) is each row with its own τ.
    generator = torch.Generator().manual_seed(4)
    current, target = torch.randn(3, 5, generator=generator), torch.randn(3, 7, generator=generator)
    tau = torch.rand(3, 5, generator=generator)
    rows = torch.cat([quantile_huber_loss(current[b:b + 1], target[b:b + 1], tau[b]) for b in range(3)])
    torch.testing.assert_close(quantile_huber_loss(current, target, tau), rows)
    with pytest.raises(ValueError, match="tau"):
        quantile_huber_loss(current, target, quantile_midpoints(4))
    with pytest.raises(ValueError, match="tau"):
        quantile_huber_loss(current, target, tau[:2])


def test_no_gradient_into_target():
    current = torch.randn(4, 6, requires_grad=True)
    target = torch.randn(4, 6, requires_grad=True)
    quantile_huber_loss(current, target, quantile_midpoints(6)).sum().backward()
    assert target.grad is None
    assert current.grad is not None and current.grad.abs().sum() > 0

    current = torch.randn(4, requires_grad=True)
    target = torch.randn(4, requires_grad=True)
    huber_td_loss(current, target).sum().backward()
    assert target.grad is None and current.grad is not None


def test_huber_td_loss():
    # u = target - current = (0.5, -3): L_1 = (0.125, 2.5).
    torch.testing.assert_close(huber_td_loss(t(1.0, 4.0), t(1.5, 1.0)), t(0.125, 2.5))
    current, target = torch.randn(9), 3 * torch.randn(9)
    torch.testing.assert_close(
        huber_td_loss(current, target, kappa=1.5),
        torch.nn.functional.huber_loss(current, target, delta=1.5, reduction="none"),
    )
    # One quantile: the quantile loss is L_κ / (2κ).
    torch.testing.assert_close(
        quantile_huber_loss(current[:, None], target[:, None], quantile_midpoints(1), kappa=1.5),
        huber_td_loss(current, target, kappa=1.5) / 3.0,
    )


# -- tiny stochastic MDP: one state, one action, terminal reward 0 or 1 with p = 1/2 ---------


def fit_quantiles(kappa: float, steps: int = 3000, n: int = 10) -> torch.Tensor:
    """θ (n quantiles) of the one-step MDP, fitted to sampled terminal transitions with Adam."""
    generator = torch.Generator().manual_seed(0)
    theta = torch.zeros(n, requires_grad=True)
    tau = quantile_midpoints(n)
    optimizer = torch.optim.Adam([theta], lr=0.01)
    for _ in range(steps):
        reward = torch.randint(0, 2, (64,), generator=generator).float()  # (B,)
        terminated = torch.ones(64)
        dummy_next = torch.zeros(64, 1, n)  # never used: every transition terminates
        target = distributional_target(reward, terminated, 0.99, dummy_next, torch.zeros(64))  # (B, n) = r
        loss = quantile_huber_loss(theta.expand(64, n), target, tau, kappa=kappa).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    return theta.detach()


@pytest.mark.parametrize("kappa", [0.0, 0.05])
def test_quantiles_of_a_coin_flip_return(kappa):
    theta = fit_quantiles(kappa)
    tau = quantile_midpoints(10)
    # The τ-quantile of Bernoulli(1/2) is 0 for τ < 1/2 and 1 for τ > 1/2.
    torch.testing.assert_close(theta[tau < 0.5], torch.zeros(5), atol=0.1, rtol=0)
    torch.testing.assert_close(theta[tau > 0.5], torch.ones(5), atol=0.1, rtol=0)


def test_large_kappa_gives_expectiles_not_quantiles():
    # With κ = 1 and returns 1 apart every u stays in the quadratic branch, and the minimiser of
    # E[|τ - 1{u<0}| u²/2] is the τ-expectile: for a coin flip on {0, 1}, θ = τ. Quantile
    # regression needs κ small against the return spread; this pins the behaviour down.
    theta = fit_quantiles(1.0)
    torch.testing.assert_close(theta, quantile_midpoints(10), atol=0.05, rtol=0)


# -- targets --------------------------------------------------------------------------------


def test_chosen():
    z = torch.arange(2 * 3 * 4, dtype=torch.float32).view(2, 3, 4)
    torch.testing.assert_close(chosen(z, torch.tensor([2, 0])), torch.stack([z[0, 2], z[1, 0]]))


def test_double_target_selection():
    # Two transitions, three actions, two quantiles each, at s′.
    # Online means: row 0 -> (1, 5, 0): argmax 1; row 1 -> (0, 0, 4): argmax 2.
    online = t([[0.0, 2.0], [4.0, 6.0], [-1.0, 1.0]], [[0.0, 0.0], [-1.0, 1.0], [3.0, 5.0]])
    # Target means: row 0 -> (10, 2, 3): argmax 0; row 1 -> (7, 1, 2): argmax 0.
    target = t([[9.0, 11.0], [1.0, 3.0], [2.0, 4.0]], [[6.0, 8.0], [0.0, 2.0], [1.0, 3.0]])
    double = select_next_actions(online, target, double=True)
    plain = select_next_actions(online, target, double=False)
    assert double.dtype == torch.long and double.tolist() == [1, 2]
    assert plain.tolist() == [0, 0]

    reward, gamma = t(1.0, -2.0), 0.5
    alive = t(0.0, 0.0)
    # Double: the target network's quantiles of the online argmax: row 0 action 1 (1, 3),
    # row 1 action 2 (1, 3): 1 + 0.5 (1, 3) = (1.5, 2.5); -2 + 0.5 (1, 3) = (-1.5, -0.5).
    torch.testing.assert_close(
        distributional_target(reward, alive, gamma, target, double), t([1.5, 2.5], [-1.5, -0.5])
    )
    # Plain: the target's own argmax, action 0: 1 + 0.5 (9, 11) = (5.5, 6.5); -2 + 0.5 (6, 8) = (1, 2).
    torch.testing.assert_close(
        distributional_target(reward, alive, gamma, target, plain), t([5.5, 6.5], [1.0, 2.0])
    )
    # Terminated rows keep only the reward (bool flags accepted).
    torch.testing.assert_close(
        distributional_target(reward, torch.tensor([True, False]), gamma, target, double),
        t([1.0, 1.0], [-1.5, -0.5]),
    )
    # γ enters linearly: γ = 0 is the reward alone.
    torch.testing.assert_close(
        distributional_target(reward, alive, 0.0, target, double), t([1.0, 1.0], [-2.0, -2.0])
    )


def test_target_is_detached():
    target_next = torch.randn(3, 4, 5, requires_grad=True)
    out = distributional_target(torch.zeros(3), torch.zeros(3), 0.9, target_next, torch.tensor([0, 1, 2]))
    assert out.shape == (3, 5) and not out.requires_grad


# -- offline objectives: CQL's regulariser and behaviour cloning ------------------------------


def test_logged_action_cross_entropy_by_hand():
    # two equal actions: log 2 whichever was logged
    torch.testing.assert_close(logged_action_cross_entropy(t([0.0, 0.0]), torch.tensor([1])), t(math.log(2)))
    # Q = (1, 2, 3), action 2 logged: log(e^1 + e^2 + e^3) - 3 = log(e^-2 + e^-1 + 1)
    expected = math.log(math.exp(-2) + math.exp(-1) + 1)
    torch.testing.assert_close(logged_action_cross_entropy(t([1.0, 2.0, 3.0]), torch.tensor([2])), t(expected))
    q = torch.randn(5, 11, generator=torch.Generator().manual_seed(0))
    actions = torch.tensor([0, 3, 10, 3, 7])
    torch.testing.assert_close(logged_action_cross_entropy(q, actions),
                               torch.nn.functional.cross_entropy(q, actions, reduction="none"))


def test_logged_action_cross_entropy_pushes_down_every_action_by_its_softmax_weight_and_up_the_logged():
    q = t([0.5, -1.0, 2.0]).requires_grad_()
    logged_action_cross_entropy(q, torch.tensor([0])).sum().backward()
    softmax = torch.softmax(q.detach(), dim=1)
    torch.testing.assert_close(q.grad, softmax - t([1.0, 0.0, 0.0]))


def test_logged_action_cross_entropy_wants_one_action_per_row():
    with pytest.raises(ValueError, match="expected q"):
        logged_action_cross_entropy(t([0.0, 1.0]), torch.tensor([0, 1]))
    with pytest.raises(ValueError, match="expected q"):
        logged_action_cross_entropy(torch.zeros(2, 3, 4), torch.tensor([0, 1]))
