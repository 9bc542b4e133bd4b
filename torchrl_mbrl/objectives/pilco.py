"""PILCO's objective: the expected return of an RBF controller over a horizon, the state distribution propagated
through a sparse-GP model by moment matching (Deisenroth and Rasmussen 2011)."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from torchrl_mbrl.modules.gp import SparseGPWorldModel

__all__ = ["PILCOLoss", "psd_cholesky", "sigma_point_expectation"]


def psd_cholesky(cov: torch.Tensor, *, max_tries: int = 7) -> torch.Tensor:
    """The Cholesky factor of a covariance that may be singular or, by round-off, a little indefinite (PILCO's
    propagated state covariances are: a deterministic velocity at reset, a nearly noiseless model): the jitter
    ``1e-9 (1 + max diag)``, raised tenfold until the factorisation succeeds."""
    sym = 0.5 * (cov + cov.mT)
    if not bool(torch.isfinite(sym.detach()).all()):  # no jitter helps, and the eigenvalues below would not converge
        raise torch.linalg.LinAlgError("the covariance holds NaN or inf (the model's moments went non-finite); it "
                                       "cannot be factorised")
    eye = torch.eye(cov.shape[-1], dtype=cov.dtype, device=cov.device)
    jitter = 1e-9 * (1.0 + float(sym.detach().diagonal().abs().max()))
    for _ in range(max_tries):
        chol, info = torch.linalg.cholesky_ex(sym + jitter * eye)
        if not bool(info):
            return chol
        jitter *= 10
    raise torch.linalg.LinAlgError(f"the covariance is not positive semi-definite (smallest eigenvalue "
                                   f"{float(torch.linalg.eigvalsh(sym.detach())[0]):.3g}); it cannot be factorised")


def sigma_point_expectation(fn: Callable[[torch.Tensor], torch.Tensor], mean: torch.Tensor, cov: torch.Tensor) -> torch.Tensor:
    """``E[fn(z)]`` for ``z ~ N(mean, cov)`` (``(n,)``, ``(n, n)``) from the ``2n`` symmetric sigma points
    ``mean +- sqrt(n) L_i`` (``L L' = cov``), equally weighted: exact for polynomials of degree up to 3 (the
    odd moments cancel, the second are matched), an approximation beyond. ``fn`` maps ``(2n, n)`` points to
    ``(2n, ...)`` values; the result is their mean. Differentiable in ``mean`` and ``cov``; a singular ``cov``
    is factored with a small jitter (:func:`psd_cholesky`)."""
    n = mean.shape[-1]
    chol = psd_cholesky(cov)
    offsets = (n ** 0.5) * chol.mT  # rows: sqrt(n) times the columns of L
    points = torch.cat([mean + offsets, mean - offsets])
    return fn(points).mean(0)


class PILCOLoss(LossModule):
    """``loss_policy = -sum_t E[r(o_t, a_t)] / H`` over the horizon ``H``, the state distribution ``N(m_t, S_t)``
    propagated analytically (Deisenroth and Rasmussen 2011, https://mlg.eng.cam.ac.uk/pub/pdf/DeiRas11.pdf):

    1. the controller's action moments at ``N(m_t, S_t + noise I)`` (the model's noise on the controller's
       input, as PILCO) and its input-output covariance give the joint Gaussian of ``[o_t, a_t]``;
    2. the expected reward of the joint by :func:`sigma_point_expectation` over the suite's reward function;
    3. the GP's moments of the delta at the joint give ``m_{t+1} = m_t + mu``,
       ``S_{t+1} = S_t + S_delta + C + C'`` with ``C = cov(o_t, delta)``.

    Undiscounted, from ``t = 0`` (MBBL's PILCO). Gradients reach the controller's parameters through every step.

    Args:
        model: the fitted dynamics (:class:`~torchrl_mbrl.modules.SparseGPWorldModel`).
        controller: ``(mean, cov) -> (action mean, action cov, cov(o)^-1 cov(o, a))``, e.g. TorchRL's
            ``RBFController`` in float64 (its sin squashing bounds the actions).
        reward: ``r(o, a) -> (..., 1)`` (:class:`~torchrl_mbrl.envs.RewardFunction`).
        horizon: ``H``.

    The TensorDict read holds the initial state distribution: ``observation_mean`` ``(D,)`` and
    ``observation_cov`` ``(D, D)``; the result holds ``loss_policy``, the ``expected_return`` and the per-step
    ``expected_reward``, ``state_mean`` and ``state_cov`` (detached, for diagnostics).

    Examples:
        >>> from torchrl.modules.models.rbf_controller import RBFController
        >>> from torchrl_mbrl.envs import RewardFunction
        >>> from torchrl_mbrl.modules import SparseGPWorldModel
        >>> from torchrl_mbrl.suite import env_spec
        >>> _ = torch.manual_seed(0)  # the data, the inducing inputs and the controller's centres
        >>> data = TensorDict(observation=torch.randn(40, 2), action=torch.rand(40, 1) * 2 - 1, batch_size=[40])
        >>> data["next", "observation"] = data["observation"] + 0.1 * data["action"]
        >>> model = SparseGPWorldModel(2, 1, num_inducing=10)
        >>> _ = model.fit(data, iterations=20)
        >>> loss = PILCOLoss(model, RBFController(2, 1, 1.0, n_basis=5).double(), RewardFunction(env_spec("MountainCar")), horizon=5)
        >>> start = TensorDict(observation_mean=torch.zeros(2, dtype=torch.float64),
        ...                    observation_cov=0.01 * torch.eye(2, dtype=torch.float64))
        >>> loss(start)["expected_reward"].shape
        torch.Size([5])
    """

    @dataclass
    class _AcceptedKeys:
        """Entries read: the initial state distribution's mean and covariance."""

        observation_mean: NestedKey = "observation_mean"
        observation_cov: NestedKey = "observation_cov"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(self, model: SparseGPWorldModel, controller: torch.nn.Module, reward: torch.nn.Module, *, horizon: int):
        super().__init__()
        if horizon < 1:
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        self.model, self.controller, self.reward, self.horizon = model, controller, reward, horizon

    def step(self, mean: torch.Tensor, cov: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One step from ``N(mean, cov)``: ``(E[r(o, a)], next mean, next cov)``."""
        d = mean.shape[-1]
        noise = self.model.gp.noise
        eye = torch.eye(d, dtype=cov.dtype, device=cov.device)
        action_mean, action_cov, gain = self.controller(mean, cov + noise * eye)
        cross = cov @ gain  # cov(o, a): PILCO's controllers return cov(o)^-1 cov(o, a)
        joint_mean = torch.cat([mean, action_mean])
        joint_cov = torch.cat([torch.cat([cov, cross], 1), torch.cat([cross.mT, action_cov], 1)])
        expected_reward = sigma_point_expectation(lambda z: self.reward(z[:, :d], z[:, d:]), joint_mean, joint_cov)
        delta_mean, delta_cov, delta_cross = self.model.moment_match(joint_mean, joint_cov)
        c = delta_cross[:d]  # cov(o, delta)
        next_cov = cov + delta_cov + c + c.mT
        return expected_reward.reshape(()), mean + delta_mean, 0.5 * (next_cov + next_cov.mT)

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        mean = tensordict.get(self.tensor_keys.observation_mean).to(torch.float64)
        cov = tensordict.get(self.tensor_keys.observation_cov).to(torch.float64)
        d = self.model.observation_dim
        if mean.shape != (d,) or cov.shape != (d, d):
            raise ValueError(f"expected observation_mean ({d},) and observation_cov ({d}, {d}), got "
                             f"{tuple(mean.shape)} and {tuple(cov.shape)}")
        rewards, means, covs = [], [], []
        for _ in range(self.horizon):
            means.append(mean.detach())
            covs.append(cov.detach())
            reward, mean, cov = self.step(mean, cov)
            rewards.append(reward)
        rewards = torch.stack(rewards)
        return TensorDict(loss_policy=-rewards.mean(), expected_return=rewards.sum().detach(),
                          expected_reward=rewards.detach(), state_mean=torch.stack(means), state_cov=torch.stack(covs))
