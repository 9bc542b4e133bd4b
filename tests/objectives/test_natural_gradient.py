"""The natural-gradient step shared by TRPO, ME-TRPO, SLBO and MB-MPO: the KL bound, the line search rules."""
from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_mbrl.modules import gaussian_actor
from torchrl_mbrl.objectives import natural_gradient_step


def _policy_problem(seed=0):
    """A Gaussian policy, a batch of its own samples and an advantage that prefers large actions."""
    torch.manual_seed(seed)
    actor = gaussian_actor(3, 2, hidden_sizes=(16,))
    td = TensorDict(observation=torch.randn(256, 3), batch_size=[256])
    with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
        td = actor(td)
        old = actor.get_dist(td.copy())
        old_log_prob = old.log_prob(td["action"])
    advantage = td["action"].sum(-1) - td["observation"][:, 0]

    def surrogate():
        return (torch.exp(actor.get_dist(td.copy()).log_prob(td["action"]) - old_log_prob) * advantage).mean()

    def kl():
        return torch.distributions.kl_divergence(old, actor.get_dist(td.copy())).mean()

    return actor, surrogate, kl


@pytest.mark.parametrize("max_kl", [0.05, 0.01, 0.001])
def test_the_step_improves_within_the_kl_bound(max_kl):
    actor, surrogate, kl = _policy_problem()
    stats = natural_gradient_step(list(actor.parameters()), surrogate, kl, max_kl=max_kl)
    assert float(stats["step_fraction"]) > 0 and float(stats["improvement"]) > 0
    assert 0 < float(kl().detach()) <= max_kl
    torch.testing.assert_close(stats["kl"], kl().detach())
    # a full step lands near the bound (the quadratic model of the KL is good at small radii)
    if float(stats["step_fraction"]) == 1.0:
        assert float(kl()) > 0.5 * max_kl


def test_on_a_quadratic_kl_the_full_step_hits_the_bound_exactly():
    theta = torch.nn.Parameter(torch.zeros(3))
    target = torch.tensor([1.0, -2.0, 0.5])
    metric = torch.tensor([1.0, 4.0, 0.25])  # KL = 0.5 sum m_i theta_i^2: the Fisher is diag(m)
    stats = natural_gradient_step([theta], lambda: -(theta - target).pow(2).sum(),
                                  lambda: 0.5 * (metric * theta.pow(2)).sum(), max_kl=0.02, damping=0.0, kl_tolerance=1.01)
    assert float(stats["step_fraction"]) == 1.0
    assert float(stats["kl"]) == pytest.approx(0.02, rel=1e-4)
    # the direction is F^-1 g: the natural gradient, not the plain one
    g = 2 * target
    natural = g / metric
    torch.testing.assert_close(theta.detach() / theta.detach().norm(), natural / natural.norm(), rtol=1e-4, atol=1e-5)


def test_the_line_search_rules():
    theta = torch.nn.Parameter(torch.zeros(2))
    kl = lambda: 0.5 * theta.pow(2).sum()  # noqa: E731
    flat = lambda: 0.0 * theta.sum() + torch.tanh(theta.sum())  # noqa: E731  improves far less than its slope predicts
    # a strict acceptance ratio rejects every fraction whose real gain is below it: the parameters stay put
    stats = natural_gradient_step([theta], flat, kl, max_kl=2.0, accept_ratio=0.999, max_backtracks=2)
    assert float(stats["step_fraction"]) == 0 and torch.equal(theta.detach(), torch.zeros(2))
    # a KL that grows much faster than its quadratic model: the check backtracks, no check takes the full step
    steep_kl = lambda: 0.5 * theta.pow(2).sum() + 1e4 * theta.pow(2).sum().pow(2)  # noqa: E731
    gain = lambda: -(theta - 1).pow(2).sum()  # noqa: E731
    checked = natural_gradient_step([theta], gain, steep_kl, max_kl=0.01)
    assert 0 < float(checked["step_fraction"]) < 1 and float(steep_kl()) <= 0.01
    with torch.no_grad():
        theta.zero_()
    unchecked = natural_gradient_step([theta], gain, steep_kl, max_kl=0.01, kl_tolerance=math.inf)
    assert float(unchecked["step_fraction"]) == 1.0 and float(steep_kl()) > 0.1
    with pytest.raises(ValueError, match="kl_tolerance"):
        natural_gradient_step([theta], gain, kl, kl_tolerance=0.5)


def test_a_zero_gradient_leaves_the_parameters_alone():
    theta = torch.nn.Parameter(torch.ones(2))
    stats = natural_gradient_step([theta], lambda: 0.0 * theta.sum(), lambda: 0.5 * (theta - 1).pow(2).sum())
    assert float(stats["step_fraction"]) == 0 and torch.equal(theta.detach(), torch.ones(2))
