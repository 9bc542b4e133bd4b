"""LQR under a KL bound: guided policy search's C-step (MD-GPS's ``TrajOptLQRPython``).

Given time-varying linear-Gaussian dynamics, a quadratic expansion of the cost, and a reference
controller (the neural policy's linearisation), :func:`kl_constrained_lqr` finds the linear-Gaussian
controller ``p`` minimising ``E_p[cost]`` subject to ``KL(p || reference) <= kl_step`` (summed over the
trajectory) by a bracketing search over the Lagrange multiplier ``eta``: each evaluation is one
:func:`kl_lqr_backward` pass on the cost ``cost / eta - log reference`` and one :func:`forward_marginals`
pass to measure the KL. All states and controls are in absolute coordinates (``x_{t+1} = F [x; u] + f``),
the cost is ``cc + cv'[x; u] + [x; u]' Cm [x; u] / 2`` per step. Loops run over time only.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import torch

from torchrl_mbrl.envs.derivatives import quadratize_reward
from torchrl_mbrl.modules.linear_gaussian import LinearGaussianController, LinearGaussianDynamics, symmetrize

__all__ = [
    "CStepResult", "QuadraticCost", "adjust_step_multiplier", "expected_cost", "forward_marginals", "kl_constrained_lqr",
    "kl_lqr_backward", "trajectory_kl",
]


@dataclass
class QuadraticCost:
    """Per-step ``cc (T,) + cv (T, D + A)' y + y' Cm (T, D + A, D + A) y / 2`` with ``y = [x; u]``."""

    cc: torch.Tensor
    cv: torch.Tensor
    Cm: torch.Tensor

    @classmethod
    def from_samples(cls, reward: Callable[[torch.Tensor, torch.Tensor], torch.Tensor], X: torch.Tensor, U: torch.Tensor
                     ) -> tuple[QuadraticCost, torch.Tensor]:
        """The cost ``-reward(x, u)`` expanded to second order around every sample ``X (N, T, D)``, ``U (N, T, A)``
        (autograd through the suite's reward), moved to absolute coordinates and averaged over the samples
        (GPS's ``_eval_cost``). Also returns the samples' per-step costs ``(N, T)``."""
        q = quadratize_reward(reward, X, U)
        grad = -torch.cat([q.rx, q.ru], -1)  # (N, T, D + A)
        hess = -torch.cat([torch.cat([q.rxx, q.rux.transpose(-1, -2)], -1), torch.cat([q.rux, q.ruu], -1)], -2)
        y = torch.cat([X, U], -1)
        hy = (hess @ y.unsqueeze(-1)).squeeze(-1)
        costs = -q.reward
        cc = costs - (y * grad).sum(-1) + 0.5 * (y * hy).sum(-1)
        cv = grad - hy
        return cls(cc.mean(0), cv.mean(0), symmetrize(hess.mean(0))), costs

    def state_dict(self) -> dict:
        return dict(self.__dict__)

    def load_state_dict(self, state: dict) -> None:
        self.__dict__.update(state)


def forward_marginals(controller: LinearGaussianController, dynamics: LinearGaussianDynamics
                      ) -> tuple[torch.Tensor, torch.Tensor]:
    """The Gaussian marginals of ``[x_t; u_t]`` under the controller and the dynamics: means ``(T, D + A)`` and
    covariances ``(T, D + A, D + A)``."""
    K, k, S = controller.K, controller.k, controller.covariance
    T, a, d = K.shape
    mu, sigma = K.new_zeros(T, d + a), K.new_zeros(T, d + a, d + a)
    x_mean, x_cov = dynamics.x0_mean, dynamics.x0_covariance
    for t in range(T):
        Kt = K[t]
        xu_cov = x_cov @ Kt.T
        sigma[t] = torch.cat([torch.cat([x_cov, xu_cov], 1), torch.cat([xu_cov.T, Kt @ xu_cov + S[t]], 1)], 0)
        mu[t] = torch.cat([x_mean, Kt @ x_mean + k[t]])
        if t < T - 1:
            Ft = dynamics.F[t]
            x_cov = symmetrize(Ft @ sigma[t] @ Ft.T + dynamics.covariance[t])
            x_mean = Ft @ mu[t] + dynamics.f[t]
    return mu, sigma


def trajectory_kl(mu: torch.Tensor, sigma: torch.Tensor, new: LinearGaussianController, reference: LinearGaussianController
                  ) -> torch.Tensor:
    """``KL(new || reference)`` of the action distributions at each step, in expectation over the state
    marginals ``mu``/``sigma`` of :func:`forward_marginals` (under ``new``), clamped at zero: ``(T,)``."""
    d = new.K.shape[-1]
    x_mean, x_cov = mu[:, :d], sigma[:, :d, :d]
    prec_ref = reference.precision
    K_diff, k_diff = reference.K - new.K, reference.k - new.k
    logdet = lambda chol: 2 * chol.diagonal(dim1=-2, dim2=-1).log().sum(-1)  # noqa: E731  (.chol names failing steps)
    mean_diff = (K_diff @ x_mean.unsqueeze(-1)).squeeze(-1) + k_diff  # E[reference mean - new mean] at x_mean
    kl = 0.5 * (
        logdet(reference.chol) - logdet(new.chol) - new.K.shape[1]
        + (prec_ref * new.covariance).sum((-1, -2))
        + (mean_diff.unsqueeze(-2) @ prec_ref @ mean_diff.unsqueeze(-1)).squeeze(-1).squeeze(-1)
        + (K_diff.transpose(-1, -2) @ prec_ref @ K_diff * x_cov).sum((-1, -2))
    )
    return kl.clamp_min(0.0)


def expected_cost(controller: LinearGaussianController, dynamics: LinearGaussianDynamics, cost: QuadraticCost) -> torch.Tensor:
    """The Laplace estimate of the expected cost per step, ``(T,)``: the quadratic cost's expectation under
    the controller's Gaussian marginals (GPS's ``estimate_cost``)."""
    mu, sigma = forward_marginals(controller, dynamics)
    Cm_mu = (cost.Cm @ mu.unsqueeze(-1)).squeeze(-1)
    return cost.cc + 0.5 * (sigma * cost.Cm).sum((-1, -2)) + 0.5 * (mu * Cm_mu).sum(-1) + (mu * cost.cv).sum(-1)


def _kl_cost(reference: LinearGaussianController) -> tuple[torch.Tensor, torch.Tensor]:
    """``-log reference(u | x)`` up to a constant, as a quadratic in ``[x; u]``: ``(Cm (T, D+A, D+A), cv (T, D+A))``."""
    P = reference.precision
    K, k = reference.K, reference.k
    PK = P @ K
    Cm = torch.cat([torch.cat([K.transpose(-1, -2) @ PK, -PK.transpose(-1, -2)], -1), torch.cat([-PK, P], -1)], -2)
    Pk = (P @ k.unsqueeze(-1)).squeeze(-1)
    cv = torch.cat([(K.transpose(-1, -2) @ Pk.unsqueeze(-1)).squeeze(-1), -Pk], -1)
    return Cm, cv


def kl_lqr_backward(dynamics: LinearGaussianDynamics, cost: QuadraticCost, reference: LinearGaussianController, eta: float,
                    *, entropy_weight: float = 0.0, eta_increment: float = 1e-4, max_eta: float = 1e16
                    ) -> tuple[LinearGaussianController, float]:
    """One backward pass on ``(cost + eta * KL-cost) / (eta + entropy_weight)``: the maximum-entropy
    linear-Gaussian controller (covariance ``Quu^-1``) and the ``eta`` it ran at.

    When ``Quu`` is not positive definite the pass restarts with ``eta = eta0 + delta``, ``delta`` doubling
    from ``eta_increment`` (the original's rule).

    Raises:
        ValueError: no positive definite solution below ``max_eta`` (ill-conditioned dynamics or cost).
    """
    F, f = dynamics.F, dynamics.f
    T, d = f.shape
    a = F.shape[-1] - d
    kl_Cm, kl_cv = _kl_cost(reference)
    eta0, delta = eta, eta_increment
    while True:
        Cm = (cost.Cm + eta * kl_Cm) / (eta + entropy_weight)
        cv = (cost.cv + eta * kl_cv) / (eta + entropy_weight)
        K, k, cov = F.new_zeros(T, a, d), F.new_zeros(T, a), F.new_zeros(T, a, a)
        Vxx, Vx = F.new_zeros(d, d), F.new_zeros(d)
        failed = False
        for t in range(T - 1, -1, -1):
            Qtt, Qt = Cm[t], cv[t]
            if t < T - 1:
                Qtt = Qtt + F[t].T @ Vxx @ F[t]
                Qt = Qt + F[t].T @ (Vx + Vxx @ f[t])
            Qtt = symmetrize(Qtt)
            chol, info = torch.linalg.cholesky_ex(Qtt[d:, d:])
            if int(info) != 0:
                failed = True
                break
            K[t] = -torch.cholesky_solve(Qtt[d:, :d], chol)
            k[t] = -torch.cholesky_solve(Qt[d:].unsqueeze(-1), chol).squeeze(-1)
            cov[t] = torch.cholesky_inverse(chol)
            Vxx = symmetrize(Qtt[:d, :d] + Qtt[:d, d:] @ K[t])
            Vx = Qt[:d] + Qtt[:d, d:] @ k[t]
        if not failed:
            return LinearGaussianController(K, k, symmetrize(cov)), eta
        eta = eta0 + delta
        delta *= 2
        if eta >= max_eta:
            raise ValueError(f"no positive definite LQR solution for any eta below {max_eta:g}: check that the dynamics "
                             "and the cost are finite and reasonably conditioned")


@dataclass
class CStepResult:
    """The C-step's controller, its ``eta``, its KL to the reference (summed over time), the target, and the
    search's evaluations."""

    controller: LinearGaussianController
    eta: float
    kl: float
    kl_step: float
    iterations: int
    converged: bool


def kl_constrained_lqr(dynamics: LinearGaussianDynamics, cost: QuadraticCost, reference: LinearGaussianController,
                       kl_step: float, *, eta: float = 1.0, min_eta: float = 1e-8, max_eta: float = 1e16,
                       max_iterations: int = 50, tolerance: float = 0.1, entropy_weight: float = 0.0) -> CStepResult:
    """Minimise the expected cost subject to ``sum_t KL_t(p || reference) <= kl_step`` (the C-step).

    The dual search of the original: start at ``eta``; a KL above the bound raises ``eta`` (the bracket's
    geometric mean, at most 10x the lower end), one below lowers it (at least a tenth of the upper end), until
    ``|KL - kl_step| < tolerance * kl_step`` or ``max_iterations`` evaluations.

    Examples:
        >>> T, D, A = 3, 1, 1
        >>> dyn = LinearGaussianDynamics(torch.ones(T, D, D + A).double(), torch.zeros(T, D).double(),
        ...     1e-2 * torch.ones(T, D, D).double(), torch.ones(D).double(), 1e-2 * torch.eye(D).double())
        >>> cost = QuadraticCost(torch.zeros(T).double(), torch.zeros(T, D + A).double(), torch.eye(D + A).expand(T, 2, 2).double())
        >>> ref = LinearGaussianController(torch.zeros(T, A, D).double(), torch.zeros(T, A).double(), torch.eye(A).expand(T, A, A).double())
        >>> r = kl_constrained_lqr(dyn, cost, ref, kl_step=0.3)
        >>> r.converged, abs(r.kl - 0.3) < 0.03
        (True, True)
    """
    if kl_step <= 0 or not 0 < min_eta < max_eta or max_iterations < 1:
        raise ValueError(f"need kl_step > 0, 0 < min_eta < max_eta and max_iterations >= 1, got {kl_step}, {min_eta}, "
                         f"{max_eta}, {max_iterations}")
    low, high = min_eta, max_eta
    for iteration in range(1, max_iterations + 1):
        controller, eta = kl_lqr_backward(dynamics, cost, reference, eta, entropy_weight=entropy_weight, max_eta=max_eta)
        mu, sigma = forward_marginals(controller, dynamics)
        kl = float(trajectory_kl(mu, sigma, controller, reference).sum())
        violation = kl - kl_step
        if abs(violation) < tolerance * kl_step:
            return CStepResult(controller, eta, kl, kl_step, iteration, True)
        if violation < 0:  # eta too large: the controller stays closer than it may
            high = eta
            eta = max(math.sqrt(low * high), 0.1 * high)
        else:
            low = eta
            eta = min(math.sqrt(low * high), 10.0 * low)
    return CStepResult(controller, eta, kl, kl_step, max_iterations, False)


def adjust_step_multiplier(predicted_improvement: float, actual_improvement: float, multiplier: float, *,
                           min_multiplier: float = 0.5, max_multiplier: float = 3.0) -> float:
    """GPS's step-size rule: model the improvement as quadratic in the KL step and move the multiplier to
    its optimum, ``predicted / (2 (predicted - actual))`` times (clamped to [0.1, 5]), within
    ``[min_multiplier, max_multiplier]``."""
    change = predicted_improvement / (2.0 * max(1e-4, predicted_improvement - actual_improvement))
    change = max(0.1, min(5.0, change))
    return max(min(change * multiplier, max_multiplier), min_multiplier)
