"""PILCO's pieces: sigma points, TorchRL's RBF controller moments against Monte Carlo, one propagated step, and the
policy gradient of PILCOLoss."""
from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.modules.models.rbf_controller import RBFController

from torchrl_mbrl.envs import RewardFunction
from torchrl_mbrl.modules import SparseGPWorldModel, moment_controller_actor
from torchrl_mbrl.objectives import PILCOLoss, psd_cholesky, sigma_point_expectation
from torchrl_mbrl.suite import env_spec

F64 = torch.float64


def _gaussian(n, scale, seed=0):
    g = torch.Generator().manual_seed(seed)
    a = torch.randn(n, n, generator=g, dtype=F64)
    return torch.randn(n, generator=g, dtype=F64), scale * (a @ a.T / n + 0.1 * torch.eye(n, dtype=F64))


def test_sigma_points_are_exact_up_to_cubics():
    mean, cov = _gaussian(4, 0.7)
    g = torch.Generator().manual_seed(1)
    a, b, c = torch.randn(4, 4, generator=g, dtype=F64), torch.randn(4, generator=g, dtype=F64), 0.3

    def quadratic_plus_cubic(z):  # z' A z + b' z + c + odd terms around the mean, whose expectation is 0
        centred = z - mean
        return (z @ a * z).sum(-1) + z @ b + c + (centred ** 3).sum(-1) + centred[:, 0] * centred[:, 1] * centred[:, 2]

    expected = torch.trace(a @ cov) + mean @ a @ mean + b @ mean + c
    # (exact but for the factorisation's jitter of 1e-9)
    torch.testing.assert_close(sigma_point_expectation(quadratic_plus_cubic, mean, cov), expected, rtol=1e-8, atol=1e-8)
    # a singular covariance (a deterministic coordinate) is factorised with a tiny jitter
    singular = cov.clone()
    singular[0, :] = singular[:, 0] = 0
    chol = psd_cholesky(singular)
    torch.testing.assert_close(chol @ chol.T, singular, rtol=0, atol=1e-7)
    with pytest.raises(torch.linalg.LinAlgError, match="not positive semi-definite"):
        psd_cholesky(-cov)


def _rbf(d, a, *, squash):
    torch.manual_seed(0)
    controller = RBFController(d, a, max_action=1.0 if squash else None, n_basis=20).double()
    with torch.no_grad():
        controller.centers.normal_()
        controller.weights.normal_()
        controller.lengthscales.fill_(math.e)
    return controller


def _rbf_outputs(controller, x):
    phi = torch.exp(-0.5 * (((x.unsqueeze(-2) - controller.centers) / controller.lengthscales) ** 2).sum(-1))
    return phi @ controller.weights


@pytest.mark.parametrize("scale", [0.01, 1.0])
def test_the_rbf_controllers_moments_match_monte_carlo(scale):
    """TorchRL's RBFController: the network's moments at a Gaussian input are exact, and so is the sin squashing of
    a Gaussian; its third output is cov(x)^-1 cov(x, u), PILCO's convention."""
    controller = _rbf(3, 2, squash=False)
    mean, cov = _gaussian(3, scale, seed=2)
    g = torch.Generator().manual_seed(3)
    x = mean + torch.randn(100_000, 3, generator=g, dtype=F64) @ torch.linalg.cholesky(cov).T
    with torch.no_grad():
        m, s, gain = controller(mean, cov)
        u = _rbf_outputs(controller, x)
    mc_cross = (x - x.mean(0)).T @ (u - u.mean(0)) / (len(u) - 1)
    assert ((m - u.mean(0)).abs() <= 4 * u.std(0) / len(u) ** 0.5 + 1e-9).all()
    assert (s - torch.cov(u.T)).abs().max() <= 0.05 * torch.cov(u.T).abs().max()
    assert (cov @ gain - mc_cross).abs().max() <= 0.05 * mc_cross.abs().max()
    sq_mean, sq_cov, sq_gain = RBFController.squash_sin(m, s, 1.0)
    z = m + torch.randn(100_000, 2, generator=g, dtype=F64) @ torch.linalg.cholesky(s).T
    v = torch.sin(z)
    assert ((sq_mean - v.mean(0)).abs() <= 4 * v.std(0) / len(v) ** 0.5 + 1e-9).all()
    assert (sq_cov - torch.cov(v.T)).abs().max() <= 0.05 * torch.cov(v.T).abs().max()
    mc = (z - z.mean(0)).T @ (v - v.mean(0)) / (len(v) - 1)
    assert (s @ sq_gain - mc).abs().max() <= 0.05 * mc.abs().max()


def _true_delta(o, a):
    """Dynamics whose delta is strongly coupled to the state (C = cov(o, delta) is about -S/2) and to the action."""
    return torch.stack([-0.5 * o[:, 0] + 0.4 * a[:, 0], 0.3 * torch.sin(o[:, 0]) - 0.3 * o[:, 1] + 0.5 * a[:, 0]], -1)


class _CoupledReward(torch.nn.Module):
    """A reward of the state, the action and their product (degree 2: exact at sigma points)."""

    def forward(self, o, a, next_o=None):
        return (o[..., :1] * a - 0.5 * a ** 2 + o[..., 1:2]).to(o.dtype)


@pytest.fixture(scope="module")
def coupled():
    """A GP fitted on the coupled dynamics, and a squashed RBF controller."""
    g = torch.Generator().manual_seed(0)
    obs = torch.rand(400, 2, generator=g) * 3 - 1.5
    act = torch.rand(400, 1, generator=g) * 2 - 1
    data = TensorDict(observation=obs, action=act, batch_size=[400])
    data["next", "observation"] = obs + _true_delta(obs, act)
    model = SparseGPWorldModel(2, 1, num_inducing=60, curb=True)
    model.fit(data, iterations=300, generator=torch.Generator().manual_seed(0))
    return model, _rbf(2, 1, squash=True)


def test_one_propagated_step_matches_monte_carlo(coupled):
    """The next state's mean and covariance, with its ``C + C'`` and the controller's cross-covariance, and the
    expected reward of the joint ``[o, a]``, against sampling the controller (its input noised by the model's noise)
    and the GP's posterior, entry by entry."""
    model, controller = coupled
    loss = PILCOLoss(model, controller, _CoupledReward(), horizon=1)
    mean = torch.tensor([0.3, -0.2], dtype=F64)
    cov = torch.tensor([[0.05, 0.02], [0.02, 0.04]], dtype=F64)
    with torch.no_grad():
        reward, next_mean, next_cov = loss.step(mean, cov)
        g = torch.Generator().manual_seed(4)
        x = mean + torch.randn(200_000, 2, generator=g, dtype=F64) @ torch.linalg.cholesky(cov).T
        noisy = x + model.gp.noise.sqrt() * torch.randn(x.shape, generator=g, dtype=F64)
        u = moment_controller_actor(controller).module(noisy)
        delta_mean, var = model.gp.predict(torch.cat([x, u], -1))
        nxt = x + delta_mean + var.sqrt() * torch.randn(delta_mean.shape, generator=g, dtype=F64)
        mc_reward = _CoupledReward()(x, u).mean()
    mc_cov = torch.cov(nxt.T)
    assert float(reward) == pytest.approx(float(mc_reward), abs=5e-3)
    torch.testing.assert_close(next_mean, nxt.mean(0), rtol=0, atol=4 * float(nxt.std(0).max()) / 200_000 ** 0.5 + 1e-3)
    torch.testing.assert_close(next_cov, mc_cov, rtol=0.03, atol=1e-4)
    # the propagation's terms matter at this tolerance: without C + C' the covariance is far off
    cross = (x - x.mean(0)).T @ (nxt - x - (nxt - x).mean(0)) / (len(x) - 1)  # cov(o, delta), about -cov / 2
    assert (cross + cross.T).abs().max() > 10 * 0.03 * mc_cov.abs().max()


def test_the_expected_return_is_differentiable_in_the_controller(coupled):
    model, controller = coupled
    loss = PILCOLoss(model, controller, RewardFunction(env_spec("MountainCar")), horizon=15)
    start = TensorDict(observation_mean=torch.tensor([-0.5, 0.0], dtype=F64),
                       observation_cov=torch.diag(torch.tensor([0.0033, 0.0], dtype=F64)))
    out = loss(start)
    assert out["expected_reward"].shape == (15,) and out["state_cov"].shape == (15, 2, 2)
    assert out["loss_policy"].item() == pytest.approx(-out["expected_reward"].mean().item())
    grads = torch.autograd.grad(out["loss_policy"], list(controller.parameters()))
    assert all(torch.isfinite(g).all() for g in grads) and sum(float(g.abs().sum()) for g in grads) > 0
    # central differences on a few weights
    eps = 1e-6
    with torch.no_grad():
        flat = controller.weights.view(-1)
        for i in (0, 7, 13):
            flat[i] += eps
            up = loss(start)["loss_policy"]
            flat[i] -= 2 * eps
            down = loss(start)["loss_policy"]
            flat[i] += eps
            assert float(grads[list(dict(controller.named_parameters())).index("weights")].view(-1)[i]) == pytest.approx(
                float((up - down) / (2 * eps)), rel=1e-4, abs=1e-8)
    with pytest.raises(ValueError, match=r"expected observation_mean \(2,\)"):
        loss(TensorDict(observation_mean=torch.zeros(3, dtype=F64), observation_cov=torch.eye(3, dtype=F64)))


def test_a_covariance_that_cannot_be_factorised_says_why():
    singular = torch.diag(torch.tensor([1.0, 0.0], dtype=F64))
    assert torch.isfinite(psd_cholesky(singular)).all()  # a jitter fixes a singular covariance
    with pytest.raises(torch.linalg.LinAlgError, match="not positive semi-definite .smallest eigenvalue -1"):
        psd_cholesky(torch.diag(torch.tensor([1.0, -1.0], dtype=F64)))
    with pytest.raises(torch.linalg.LinAlgError, match="holds NaN or inf"):
        psd_cholesky(torch.tensor([[1.0, float("nan")], [float("nan"), 1.0]], dtype=F64))
