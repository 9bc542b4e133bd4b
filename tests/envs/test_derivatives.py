"""Linearisation (autograd, finite differences, MuJoCo's mjd) and reward quadratisation."""
from __future__ import annotations

import math

import pytest
import torch

from torchrl_mbrl.envs import RewardFunction, linearize, quadratize_reward
from torchrl_mbrl.envs.derivatives import linearization_method
from torchrl_mbrl.modules import EnsembleWorldModel
from torchrl_mbrl.suite import env_spec, ground_truth_dynamics, make_env


def _pendulum_rows(n: int, gen: torch.Generator) -> tuple[torch.Tensor, torch.Tensor]:
    # on the unit circle, as real observations are (the state is rebuilt with atan2)
    theta = (torch.rand(n, generator=gen, dtype=torch.float64) * 2 - 1) * math.pi
    obs = torch.stack([theta.cos(), theta.sin(), torch.randn(n, generator=gen, dtype=torch.float64)], -1)
    return obs, torch.rand(n, 1, generator=gen, dtype=torch.float64) * 1.6 - 0.8


@pytest.mark.parametrize("name", ["Pendulum", "MountainCar", "CartPole"])
def test_autograd_and_finite_differences_agree_on_the_classic_ground_truth(name):
    gen = torch.Generator().manual_seed(0)
    model = ground_truth_dynamics(name)
    if name == "Pendulum":
        obs, act = _pendulum_rows(32, gen)
    else:  # real observations from a short episode
        td = make_env(name, seed=0).rollout(32)
        obs = td["observation"].double()
        act = torch.rand(len(obs), 1, generator=gen, dtype=torch.float64) * 1.6 - 0.8
    assert linearization_method(model) == "autograd"
    exact = linearize(model, obs, act)
    approx = linearize(model, obs, act, method="fd")
    torch.testing.assert_close(approx.next_observation, exact.next_observation)
    torch.testing.assert_close(approx.fx, exact.fx, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(approx.fu, exact.fu, atol=1e-4, rtol=1e-4)
    if name == "CartPole":  # the thresholded force: no action derivative anywhere
        assert exact.fu.abs().max() == 0


def test_finite_differences_and_mjd_agree_on_halfcheetah():
    model = ground_truth_dynamics("HalfCheetah", num_threads=1)
    # the rollout's random actions come from the global RNG: pinned, so the states do not depend on the tests run
    # before this one (at some states a contact switches within the finite-difference step, and the two disagree)
    torch.manual_seed(0)
    obs = make_env("HalfCheetah", seed=0).rollout(12)["observation"].double()
    act = torch.rand(len(obs), 6, generator=torch.Generator().manual_seed(1), dtype=torch.float64) * 1.6 - 0.8
    assert linearization_method(model) == "fd"
    fd = linearize(model, obs, act, method="fd")
    mjd = linearize(model, obs, act, method="mjd")
    torch.testing.assert_close(mjd.next_observation, fd.next_observation)
    scale = fd.fx.abs().max()
    assert (mjd.fx - fd.fx).abs().max() / scale < 2e-3
    assert (mjd.fu - fd.fu).abs().max() / fd.fu.abs().max() < 2e-3


def test_linearisation_keeps_leading_dimensions_and_checks_its_inputs():
    model = ground_truth_dynamics("Pendulum")
    obs, act = _pendulum_rows(6, torch.Generator().manual_seed(0))
    lin = linearize(model, obs.reshape(2, 3, 3), act.reshape(2, 3, 1), method="fd")
    assert lin.fx.shape == (2, 3, 3, 3) and lin.fu.shape == (2, 3, 3, 1)
    with pytest.raises(ValueError, match="unknown linearisation method 'newton'.*autograd"):
        linearize(model, obs, act, method="newton")
    with pytest.raises(ValueError, match="differ"):
        linearize(model, obs, act[:2])
    with pytest.raises(ValueError, match="mjd.*HalfCheetah"):
        linearize(model, obs, act, method="mjd")
    with pytest.raises(ValueError, match="mjd.*RK4"):  # InvertedPendulum integrates with RK4
        linearization_method(ground_truth_dynamics("InvertedPendulum"), "mjd")
    with pytest.raises(ValueError, match="not differentiable"):
        linearization_method(ground_truth_dynamics("Reacher"), "autograd")


def test_autograd_linearises_a_learned_ensemble_row_by_row():
    torch.manual_seed(0)
    model = EnsembleWorldModel(3, 1, num_members=3, hidden_sizes=(16, 16), propagation="expectation")
    obs, act = torch.randn(8, 3), torch.randn(8, 1)
    lin = linearize(model, obs, act)
    for row in range(8):
        fx, fu = torch.autograd.functional.jacobian(
            lambda o, a: model.predict(o[None], a[None])[0], (obs[row], act[row]))
        torch.testing.assert_close(lin.fx[row], fx)
        torch.testing.assert_close(lin.fu[row], fu)
    # the model computes in float32: finite differences need a larger step there
    coarse = linearize(model, obs, act, method="fd", eps=1e-3)
    torch.testing.assert_close(coarse.fx, lin.fx, atol=5e-3, rtol=5e-2)


@pytest.mark.parametrize("name", ["Pendulum", "Reacher", "HalfCheetah", "Hopper-ET"])
def test_quadratisation_matches_the_per_row_hessian(name):
    spec = env_spec(name)
    reward = RewardFunction(spec)
    gen = torch.Generator().manual_seed(0)
    obs = torch.randn(5, spec.observation_dim, generator=gen, dtype=torch.float64)
    act = torch.rand(5, spec.action_dim, generator=gen, dtype=torch.float64) * 1.6 - 0.8
    q = quadratize_reward(reward, obs, act)
    d = spec.observation_dim
    for row in range(5):
        z = torch.cat([obs[row], act[row]])
        scalar = lambda v: reward(v[None, :d], v[None, d:]).reshape(())  # noqa: E731
        hess = torch.autograd.functional.hessian(scalar, z)
        grad = torch.autograd.functional.jacobian(scalar, z)
        torch.testing.assert_close(q.reward[row], scalar(z))
        torch.testing.assert_close(q.rx[row], grad[:d])
        torch.testing.assert_close(q.ru[row], grad[d:])
        torch.testing.assert_close(q.rxx[row], hess[:d, :d])
        torch.testing.assert_close(q.ruu[row], hess[d:, d:])
        torch.testing.assert_close(q.rux[row], hess[d:, :d])
