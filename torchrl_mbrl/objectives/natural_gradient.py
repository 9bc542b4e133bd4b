"""One natural-gradient step under a KL trust region: TRPO's update, shared by TRPO, ME-TRPO, SLBO and MB-MPO.

The step is a function of closures, not of a policy class: ``surrogate()`` and ``kl()`` evaluate the
objective and the mean KL to the old policy at the parameters' current values, so the same step serves a
plain actor, a policy read through a functional parameter swap, or a meta-objective whose gradient flows
through an inner update.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from torch.nn.utils import parameters_to_vector, vector_to_parameters

__all__ = ["check_step_settings", "conjugate_gradient", "fisher_vector_product", "natural_gradient_step"]


def conjugate_gradient(
    matvec: Callable[[torch.Tensor], torch.Tensor], b: torch.Tensor, *, iters: int = 10, tol: float = 1e-10
) -> torch.Tensor:
    """Solve ``A x = b`` for symmetric positive-definite ``A`` given only ``v -> A v``.

    Examples:
        >>> a = torch.tensor([[4.0, 1.0], [1.0, 3.0]])
        >>> conjugate_gradient(lambda v: a @ v, torch.tensor([1.0, 2.0]))
        tensor([0.0909, 0.6364])
    """
    x = torch.zeros_like(b)
    r, p = b.clone(), b.clone()
    rr = r @ r
    for _ in range(iters):
        if rr < tol:
            break
        ap = matvec(p)
        alpha = rr / (p @ ap)
        x = x + alpha * p
        r = r - alpha * ap
        rr_new = r @ r
        p = r + (rr_new / rr) * p
        rr = rr_new
    return x


def _flat_grad(output: torch.Tensor, params: Sequence[torch.Tensor], **kwargs) -> torch.Tensor:
    grads = torch.autograd.grad(output, params, allow_unused=True, **kwargs)
    return torch.cat([(torch.zeros_like(p) if g is None else g).reshape(-1) for p, g in zip(params, grads)])


def fisher_vector_product(
    params: Sequence[torch.Tensor], kl: Callable[[], torch.Tensor], vector: torch.Tensor, *, damping: float = 0.0
) -> torch.Tensor:
    """``(F + damping I) v``, ``F`` the Hessian of ``kl()`` in ``params`` (the Fisher, where ``kl`` is the mean KL
    to the policy at its current parameters), by double backward."""
    kl_grad = _flat_grad(kl(), params, create_graph=True)
    return _flat_grad(kl_grad @ vector, params) + damping * vector


def check_step_settings(max_kl: float, damping: float, cg_iters: int, max_backtracks: int, backtrack_ratio: float,
                        kl_tolerance: float = 1.0, accept_ratio: float = 0.0) -> None:
    """``ValueError`` naming the values unless they make a valid :func:`natural_gradient_step`."""
    if (max_kl <= 0 or damping < 0 or cg_iters < 1 or max_backtracks < 1 or not 0 < backtrack_ratio < 1
            or kl_tolerance < 1 or accept_ratio < 0):
        raise ValueError(
            f"need max_kl > 0, damping >= 0, cg_iters >= 1, max_backtracks >= 1, 0 < backtrack_ratio < 1, "
            f"kl_tolerance >= 1, accept_ratio >= 0; got {max_kl}, {damping}, {cg_iters}, {max_backtracks}, "
            f"{backtrack_ratio}, {kl_tolerance}, {accept_ratio}"
        )


def natural_gradient_step(
    params: Sequence[torch.nn.Parameter],
    surrogate: Callable[[], torch.Tensor],
    kl: Callable[[], torch.Tensor],
    *,
    max_kl: float = 0.01,
    damping: float = 0.1,
    cg_iters: int = 10,
    max_backtracks: int = 10,
    backtrack_ratio: float = 0.5,
    kl_tolerance: float = 1.0,
    accept_ratio: float = 0.0,
) -> dict[str, torch.Tensor]:
    """Maximise ``surrogate`` by one KL-constrained natural-gradient step on ``params``, in place.

    The gradient ``g`` of ``surrogate()``; the direction ``s = (F + damping I)^-1 g`` by ``cg_iters``
    conjugate-gradient iterations, with ``F v`` the Hessian-vector product of ``kl()`` (the Fisher at the
    old policy, where the KL and its gradient vanish); the full step ``sqrt(2 max_kl / s^T F s) s``; then a
    backtracking line search over the fractions ``backtrack_ratio^0 .. ^(max_backtracks-1)`` that accepts
    the first whose surrogate improves, by more than ``accept_ratio`` times the linear prediction
    ``fraction * g^T step``, and whose KL is at most ``kl_tolerance * max_kl``. With no acceptable fraction
    the parameters are left as they were. The originals' line searches: TRPO's and MBBL's ``accept_ratio=0,
    kl_tolerance=1``; rllab's (ME-TRPO) ``accept_ratio=0.1`` and no KL check (``kl_tolerance=inf``); SLBO's
    ``kl_tolerance=1.5``.

    Args:
        params: the parameters to move (those with ``requires_grad``).
        surrogate: the objective at the parameters' current values (differentiable in ``params``).
        kl: the mean ``KL(pi_old || pi)`` at the current values, zero at the start (differentiable twice).

    Returns:
        Detached scalars: ``surrogate`` (before the step), ``improvement``, ``kl`` (after it),
        ``step_fraction`` (0: rejected) and ``expected_improvement`` (``g^T step`` of the full step).

    Examples:
        >>> theta = torch.nn.Parameter(torch.zeros(2))
        >>> target = torch.tensor([1.0, -1.0])
        >>> stats = natural_gradient_step([theta], lambda: -(theta - target).pow(2).sum(),
        ...                               lambda: 0.5 * theta.pow(2).sum(), max_kl=0.01, damping=0.0)
        >>> bool(0 < stats["kl"] <= 0.01), bool(stats["improvement"] > 0)
        (True, True)
    """
    check_step_settings(max_kl, damping, cg_iters, max_backtracks, backtrack_ratio, kl_tolerance, accept_ratio)
    params = [p for p in params if p.requires_grad]
    zero = torch.zeros((), device=params[0].device)
    before = surrogate()
    stats = {"surrogate": before.detach(), "improvement": zero, "kl": zero.clone(),
             "step_fraction": zero.clone(), "expected_improvement": zero.clone()}
    grad = _flat_grad(before, params)
    if not torch.isfinite(grad).all() or grad.abs().max() == 0:
        return stats
    before = before.detach()

    def fvp(vector: torch.Tensor) -> torch.Tensor:
        return fisher_vector_product(params, kl, vector, damping=damping)

    direction = conjugate_gradient(fvp, grad, iters=cg_iters)
    curvature = direction @ fvp(direction)
    step = torch.sqrt(2 * max_kl / curvature.clamp_min(1e-12)) * direction
    expected = (grad @ step).detach()
    stats["expected_improvement"] = expected
    old = parameters_to_vector(params).detach()
    fraction = 1.0
    with torch.no_grad():
        for _ in range(max_backtracks):
            vector_to_parameters(old + fraction * step, params)
            improvement, divergence = surrogate() - before, kl()
            accepted = improvement > 0 and improvement > accept_ratio * fraction * expected
            if torch.isfinite(divergence) and divergence <= kl_tolerance * max_kl and accepted:
                stats.update(improvement=improvement.detach(), kl=divergence.detach(),
                             step_fraction=torch.tensor(fraction, device=old.device))
                return stats
            fraction *= backtrack_ratio
        vector_to_parameters(old, params)  # no acceptable step: keep the old policy
    return stats
