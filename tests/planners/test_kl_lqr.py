"""GPS's C-step: marginals and KL against Monte Carlo, the loose bound is LQR, the dual search meets the bound."""
from __future__ import annotations

import pytest
import torch

from torchrl_mbrl.modules import LinearGaussianController, LinearGaussianDynamics
from torchrl_mbrl.planners import (
    QuadraticCost, adjust_step_multiplier, expected_cost, forward_marginals, kl_constrained_lqr, kl_lqr_backward, trajectory_kl,
)

DT = torch.float64
T, D, A = 6, 2, 1


def problem(seed=0, noise=1e-2):
    g = torch.Generator().manual_seed(seed)
    Ax = torch.tensor([[1.0, 0.1], [0.0, 1.0]], dtype=DT)
    Bu = torch.tensor([[0.0], [0.1]], dtype=DT)
    F = torch.cat([Ax, Bu], 1).expand(T, D, D + A).clone()
    f = 0.01 * torch.randn(T, D, generator=g, dtype=DT)
    dyn = LinearGaussianDynamics(F, f, noise * torch.eye(D, dtype=DT).expand(T, D, D).clone(),
                                 torch.tensor([1.0, -0.5], dtype=DT), 0.05 * torch.eye(D, dtype=DT))
    Cm = torch.diag(torch.tensor([1.0, 0.1, 0.01], dtype=DT)).expand(T, 3, 3).clone()
    cost = QuadraticCost(torch.zeros(T, dtype=DT), 0.05 * torch.randn(T, D + A, generator=g, dtype=DT), Cm)
    reference = LinearGaussianController(0.3 * torch.randn(T, A, D, generator=g, dtype=DT), torch.zeros(T, A, dtype=DT),
                                         0.5 * torch.eye(A, dtype=DT).expand(T, A, A).clone())
    return dyn, cost, reference


def sample(controller, dyn, n, generator):
    x = dyn.x0_mean + torch.randn(n, D, generator=generator, dtype=DT) @ torch.linalg.cholesky(dyn.x0_covariance).T
    xs, us = [], []
    for t in range(T):
        u = controller.mean(x.unsqueeze(-2).expand(n, T, D))[:, t] + torch.randn(n, A, generator=generator, dtype=DT) @ controller.chol[t].T
        xs.append(x), us.append(u)
        x = torch.cat([x, u], -1) @ dyn.F[t].T + dyn.f[t] + torch.randn(n, D, generator=generator, dtype=DT) @ torch.linalg.cholesky(dyn.covariance[t]).T
    return torch.stack(xs, 1), torch.stack(us, 1)


def gaussian_log_prob(u, mean, cov):
    return torch.distributions.MultivariateNormal(mean, covariance_matrix=cov).log_prob(u)


def test_the_marginals_and_the_kl_match_monte_carlo():
    dyn, cost, reference = problem()
    controller, _ = kl_lqr_backward(dyn, cost, reference, eta=0.5)
    mu, sigma = forward_marginals(controller, dyn)
    g = torch.Generator().manual_seed(1)
    X, U = sample(controller, dyn, 200_000, g)
    Y = torch.cat([X, U], -1)
    assert torch.allclose(Y.mean(0), mu, atol=5e-3)
    assert torch.allclose(torch.stack([torch.cov(Y[:, t].T) for t in range(T)]), sigma, atol=5e-3)
    kl = trajectory_kl(mu, sigma, controller, reference)
    for t in range(T):
        x = X[:, t]
        new_mean = x @ controller.K[t].T + controller.k[t]
        ref_mean = x @ reference.K[t].T + reference.k[t]
        mc = (gaussian_log_prob(U[:, t], new_mean, controller.covariance[t])
              - gaussian_log_prob(U[:, t], ref_mean, reference.covariance[t])).mean()
        assert float(kl[t]) == pytest.approx(float(mc), abs=1e-2, rel=2e-2)
    # the Laplace cost estimate is the quadratic cost's Monte Carlo mean
    y = Y.unsqueeze(-1)
    mc_cost = (cost.cc + (cost.cv * Y).sum(-1) + 0.5 * (y.transpose(-1, -2) @ cost.Cm @ y).squeeze(-1).squeeze(-1)).mean(0)
    assert torch.allclose(expected_cost(controller, dyn, cost), mc_cost, atol=5e-3)


def optimal_mean_actions(dyn, cost):
    """The cost-minimising actions of the noise-free system from x0_mean: the quadratic program solved directly."""
    def total(u_flat):
        u = u_flat.reshape(T, A)
        x, j = dyn.x0_mean, 0.0
        for t in range(T):
            y = torch.cat([x, u[t]])
            j = j + cost.cc[t] + cost.cv[t] @ y + 0.5 * y @ cost.Cm[t] @ y
            x = dyn.F[t] @ y + dyn.f[t]
        return j
    zero = torch.zeros(T * A, dtype=DT)
    H = torch.autograd.functional.hessian(total, zero)
    g = torch.autograd.functional.jacobian(total, zero)
    return torch.linalg.solve(H, -g).reshape(T, A)


def test_with_a_loose_bound_the_c_step_is_lqr():
    dyn, cost, reference = problem()
    result = kl_constrained_lqr(dyn, cost, reference, kl_step=1e8)
    assert not result.converged and result.eta < 1e-6  # the bound never binds: eta falls to its floor
    mu, _ = forward_marginals(result.controller, dyn)
    assert torch.allclose(mu[:, D:], optimal_mean_actions(dyn, cost), atol=1e-5)
    assert float(result.controller.covariance.max()) < 1e-4  # eta / Quu: a nearly deterministic controller


@pytest.mark.parametrize("kl_step", [0.05, 0.5, 3.0])
def test_the_dual_search_meets_the_kl_bound_within_ten_percent(kl_step):
    dyn, cost, reference = problem(seed=2)
    result = kl_constrained_lqr(dyn, cost, reference, kl_step=kl_step)
    assert result.converged
    assert abs(result.kl - kl_step) < 0.1 * kl_step
    mu, sigma = forward_marginals(result.controller, dyn)
    assert float(trajectory_kl(mu, sigma, result.controller, reference).sum()) == pytest.approx(result.kl)
    # a tighter bound keeps the controller closer: its expected cost cannot be lower than a looser bound's
    looser = kl_constrained_lqr(dyn, cost, reference, kl_step=2 * kl_step)
    assert expected_cost(looser.controller, dyn, cost).sum() <= expected_cost(result.controller, dyn, cost).sum() + 1e-9


def test_a_large_eta_returns_the_reference():
    dyn, cost, reference = problem()
    controller, eta = kl_lqr_backward(dyn, cost, reference, eta=1e10)
    assert eta == 1e10
    assert torch.allclose(controller.K, reference.K, atol=1e-6) and torch.allclose(controller.covariance, reference.covariance, atol=1e-6)


def test_a_non_convex_cost_raises_eta_until_the_q_function_is_positive_definite():
    dyn, cost, reference = problem()
    cost.Cm[:, D:, D:] = -10.0  # the action's own curvature is concave: eta must make up for it
    controller, eta = kl_lqr_backward(dyn, cost, reference, eta=1e-3)
    assert eta > 1e-3
    assert bool((torch.linalg.eigvalsh(controller.covariance) > 0).all())


def test_the_step_multiplier_grows_when_the_step_kept_its_promise():
    assert adjust_step_multiplier(1.0, 1.0, 1.0) == 3.0  # actual = predicted: as far as allowed
    assert adjust_step_multiplier(1.0, -5.0, 1.0) == 0.5  # worse than before: the floor
    assert adjust_step_multiplier(1.0, 0.5, 1.0) == pytest.approx(1.0)  # half the promise: predicted / 2 (pred - act)


def test_the_quadratic_cost_is_the_rewards_expansion_in_absolute_coordinates():
    def reward(o, a):  # r = -(o - 1)^2 - 2 a^2 + o a
        return (-(o - 1) ** 2 - 2 * a ** 2 + o * a).sum(-1)

    g = torch.Generator().manual_seed(3)
    X, U = torch.randn(4, 5, 1, generator=g, dtype=DT), torch.randn(4, 5, 1, generator=g, dtype=DT)
    cost, per_sample = QuadraticCost.from_samples(reward, X, U)
    assert torch.allclose(per_sample, -reward(X, U))
    y = torch.randn(5, 2, generator=g, dtype=DT)  # the expansion of a quadratic reward is exact everywhere
    quadratic = cost.cc + (cost.cv * y).sum(-1) + 0.5 * (y.unsqueeze(-2) @ cost.Cm @ y.unsqueeze(-1)).squeeze(-1).squeeze(-1)
    assert torch.allclose(quadratic, -reward(y[:, :1], y[:, 1:]), atol=1e-12)
