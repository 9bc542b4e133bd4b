"""Batched LQR for trajectory optimisation: the Riccati backward pass with Levenberg-Marquardt damping, the
closed-loop forward pass and its backtracking line search (iLQG; GPS's KL-bounded pass is in :mod:`.kl_lqr`).

Everything works on many candidate trajectories at once: leading dimensions ``(N,)`` are candidates, then
time. Costs are minimised (iLQG's cost is the negative reward). Shapes, with horizon ``H``, observation size
``D`` and action size ``A``:

- dynamics Jacobians ``fx (N, H, D, D)``, ``fu (N, H, D, A)``;
- cost expansion ``lx (N, H + 1, D)``, ``lxx (N, H + 1, D, D)`` (the last entry is the terminal cost),
  ``lu (N, H, A)``, ``luu (N, H, A, A)``, ``lux (N, H, A, D)``;
- the controller ``u = u_hat + alpha k + K (x - x_hat)``: ``K (N, H, A, D)``, ``k (N, H, A)``.

The damping follows Tassa, Erez and Todorov (IROS 2012): the regularisation is on the value function,
``Quu + mu fu'fu`` and ``Qux + mu fu'fx``, raised with a growing multiplier when ``Quu`` is not positive
definite or a line search fails, and lowered after a successful step.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import torch

__all__ = ["DampingSchedule", "LQRSolution", "closed_loop_rollout", "line_search", "lqr_backward"]


@dataclass(frozen=True)
class DampingSchedule:
    """The Levenberg-Marquardt damping ``mu`` and its update rule (MBBL's ``ilqr_config.py`` defaults).

    Attributes:
        initial: ``mu`` at the start of every plan (a plan starts from ``min(initial, mu)``).
        minimum: floor of ``mu``; a decrease that goes below it lands on it.
        maximum: above it a candidate gives up its backward pass (no controller for that plan step).
        factor: the multiplier's growth per failure (and shrinkage per success).
    """

    initial: float = 0.1
    minimum: float = 1e-3
    maximum: float = 1e10
    factor: float = 1.6

    def __post_init__(self):
        if not 0 <= self.minimum <= self.initial <= self.maximum or self.factor <= 1:
            raise ValueError(
                f"need 0 <= minimum <= initial <= maximum and factor > 1, got minimum={self.minimum}, "
                f"initial={self.initial}, maximum={self.maximum}, factor={self.factor}"
            )

    def increase(self, mu: torch.Tensor, multiplier: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        multiplier = torch.clamp(multiplier * self.factor, min=self.factor)
        return torch.clamp(mu * multiplier, min=self.minimum), multiplier

    def decrease(self, mu: torch.Tensor, multiplier: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        multiplier = torch.clamp(multiplier / self.factor, max=1.0 / self.factor)
        # at the floor the product is zeroed and clamped back to the floor, as in Tassa's rule
        return torch.clamp(mu * multiplier * (mu > self.minimum), min=self.minimum), multiplier

    def update(self, mu, multiplier, success: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Decrease where ``success``, increase elsewhere."""
        down, up = self.decrease(mu, multiplier), self.increase(mu, multiplier)
        return torch.where(success, down[0], up[0]), torch.where(success, down[1], up[1])


@dataclass
class LQRSolution:
    """A backward pass's controller and the model's predicted cost change ``dJ1 alpha + dJ2 alpha^2``.

    Attributes:
        K / k: feedback gains ``(N, H, A, D)`` and open-loop steps ``(N, H, A)``; zero at the steps the pass
            never reached (a step budget shorter than the horizon) and everywhere for a candidate that gave up;
            a step reached only before a restart keeps the abandoned pass's gains (as MBBL's loop).
        expected_linear / expected_quadratic: ``dJ1 = sum_t k'Qu`` and ``dJ2 = sum_t k'Quu k / 2``, ``(N,)``.
        damping / multiplier: the candidates' ``mu`` and multiplier after the pass's increases.
        solved: ``(N,)`` whether every step of the horizon got a controller.
    """

    K: torch.Tensor
    k: torch.Tensor
    expected_linear: torch.Tensor
    expected_quadratic: torch.Tensor
    damping: torch.Tensor
    multiplier: torch.Tensor
    solved: torch.Tensor


def _t(x: torch.Tensor) -> torch.Tensor:
    return x.transpose(-1, -2)


def lqr_backward(
    fx: torch.Tensor,
    fu: torch.Tensor,
    lx: torch.Tensor,
    lu: torch.Tensor,
    lxx: torch.Tensor,
    luu: torch.Tensor,
    lux: torch.Tensor,
    *,
    damping: torch.Tensor | float = 0.0,
    multiplier: torch.Tensor | float = 1.0,
    schedule: DampingSchedule | None = None,
    step_budget: int | None = None,
) -> LQRSolution:
    """The Riccati backward pass for every candidate at once (shapes in the module docstring).

    A candidate whose damped ``Quu`` is not positive definite (its Cholesky fails) raises its damping with
    ``schedule`` and restarts from the last step, the others carry on; a candidate whose damping passes
    ``schedule.maximum`` (or cannot grow: a zero damping with a zero floor) gives up. ``step_budget`` caps
    the loop's ticks (steps solved plus restarts) per candidate: MBBL's loop stopped after 9 ticks, so only
    the last 9 steps of its horizon got a controller.

    Args:
        damping / multiplier: ``mu`` and the schedule's multiplier per candidate (or one value).
        schedule: the damping rule (default: :class:`DampingSchedule`'s; ``damping=0`` with it still works,
            raised only on a failure).
        step_budget: ``None``: until every step is solved (or the candidate gives up).

    Examples:
        >>> N, H, D, A = 2, 5, 3, 1
        >>> fx, fu = torch.eye(D).expand(N, H, D, D), torch.ones(N, H, D, A)
        >>> eye = lambda n, T: torch.eye(n).expand(N, T, n, n)
        >>> sol = lqr_backward(fx, fu, torch.ones(N, H + 1, D), torch.zeros(N, H, A), eye(D, H + 1), eye(A, H),
        ...                    torch.zeros(N, H, A, D))
        >>> sol.K.shape, bool(sol.solved.all())
        (torch.Size([2, 5, 1, 3]), True)
    """
    schedule = schedule or DampingSchedule()
    n, horizon, d, a = fu.shape[0], fu.shape[1], fu.shape[2], fu.shape[3]
    expected = {"fx": (n, horizon, d, d), "lx": (n, horizon + 1, d), "lu": (n, horizon, a), "lxx": (n, horizon + 1, d, d),
                "luu": (n, horizon, a, a), "lux": (n, horizon, a, d)}
    for name, tensor in zip(expected, (fx, lx, lu, lxx, luu, lux)):
        if tuple(tensor.shape) != expected[name]:
            raise ValueError(f"{name}: expected shape {expected[name]} (from fu {tuple(fu.shape)}), got {tuple(tensor.shape)}")
    like = dict(dtype=fu.dtype, device=fu.device)
    mu = torch.as_tensor(damping, **like).expand(n).clone()
    mult = torch.as_tensor(multiplier, **like).expand(n).clone()
    K, k = torch.zeros(n, horizon, a, d, **like), torch.zeros(n, horizon, a, **like)
    q_u, q_uu = torch.zeros(n, horizon, a, **like), torch.zeros(n, horizon, a, a, **like)
    v_x, v_xx = torch.zeros(n, horizon + 1, d, **like), torch.zeros(n, horizon + 1, d, d, **like)
    v_x[:, -1], v_xx[:, -1] = lx[:, -1], lxx[:, -1]

    rows = torch.arange(n, device=fu.device)
    pos = torch.full((n,), horizon - 1, dtype=torch.long, device=fu.device)
    ticks = torch.zeros(n, dtype=torch.long, device=fu.device)
    done = torch.zeros(n, dtype=torch.bool, device=fu.device)
    abandoned = torch.zeros_like(done)
    while not bool(done.all()):
        # every unfinished candidate advances one tick at its own time step
        live = rows[~done]
        t = pos[live]
        f_x, f_u = fx[live, t], fu[live, t]
        vxx = v_xx[live, t + 1]
        fu_vxx = _t(f_u) @ vxx
        quu = luu[live, t] + fu_vxx @ f_u
        chol, info = torch.linalg.cholesky_ex(quu + mu[live, None, None] * (_t(f_u) @ f_u))
        ok = info == 0
        fail_rows, ok_rows = live[~ok], live[ok]
        stuck = torch.zeros_like(done)
        if len(fail_rows):  # not positive definite: more damping, and start the pass again
            before = mu[fail_rows]
            mu[fail_rows], mult[fail_rows] = schedule.increase(before, mult[fail_rows])
            pos[fail_rows] = horizon - 1
            stuck[fail_rows] = mu[fail_rows] <= before  # a zero floor cannot grow: give up rather than loop
        if len(ok_rows):
            t, f_x, f_u, vxx, fu_vxx, quu, chol = t[ok], f_x[ok], f_u[ok], vxx[ok], fu_vxx[ok], quu[ok], chol[ok]
            vx = v_x[ok_rows, t + 1]
            qx = lx[ok_rows, t] + (_t(f_x) @ vx.unsqueeze(-1)).squeeze(-1)
            qu = lu[ok_rows, t] + (_t(f_u) @ vx.unsqueeze(-1)).squeeze(-1)
            qxx = lxx[ok_rows, t] + _t(f_x) @ vxx @ f_x
            qux = lux[ok_rows, t] + fu_vxx @ f_x
            qux_reg = qux + mu[ok_rows, None, None] * (_t(f_u) @ f_x)
            gains = -torch.cholesky_solve(torch.cat([qu.unsqueeze(-1), qux_reg], -1), chol)  # (P, A, 1 + D)
            kk, KK = gains[..., 0], gains[..., 1:]
            KT_quu = _t(KK) @ quu
            v_x[ok_rows, t] = (qx + (KT_quu @ kk.unsqueeze(-1)).squeeze(-1) + (_t(KK) @ qu.unsqueeze(-1)).squeeze(-1)
                               + (_t(qux) @ kk.unsqueeze(-1)).squeeze(-1))
            new_vxx = qxx + KT_quu @ KK + _t(KK) @ qux + _t(qux) @ KK
            v_xx[ok_rows, t] = 0.5 * (new_vxx + _t(new_vxx))
            K[ok_rows, t], k[ok_rows, t], q_u[ok_rows, t], q_uu[ok_rows, t] = KK, kk, qu, quu
            pos[ok_rows] = t - 1
        ticks[live] += 1
        out_of_budget = (ticks >= step_budget) if step_budget is not None else torch.zeros_like(done)
        gave_up = (mu > schedule.maximum) | stuck
        done = done | (pos < 0) | out_of_budget | gave_up
        abandoned = abandoned | gave_up
    solved = pos < 0
    gave_up = abandoned & ~solved
    K[gave_up], k[gave_up] = 0.0, 0.0  # its partial controller came from a pass it abandoned
    dj1 = (k * q_u).sum((-1, -2))
    dj2 = 0.5 * (k.unsqueeze(-2) @ q_uu @ k.unsqueeze(-1)).squeeze(-1).squeeze(-1).sum(-1)
    return LQRSolution(K, k, dj1, dj2, mu, mult, solved)


Transition = Callable[[torch.Tensor, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]


def closed_loop_rollout(
    transition: Transition,
    terminal_cost: Callable[[torch.Tensor], torch.Tensor],
    x: torch.Tensor,
    u: torch.Tensor,
    K: torch.Tensor,
    k: torch.Tensor,
    alpha: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Run ``u_t = u_hat_t + alpha k_t + K_t (x_t - x_hat_t)`` from ``x_hat_0`` through ``transition``.

    Args:
        transition: ``(obs (R, D), act (R, A)) -> (next_obs (R, D), cost (R,))``.
        terminal_cost: ``obs (R, D) -> (R,)``.
        x / u: the nominal trajectory ``(R, H + 1, D)`` and actions ``(R, H, A)``.
        K / k: the controller; alpha ``(R,)`` the step size per row.

    Returns:
        the new states ``(R, H + 1, D)``, actions ``(R, H, A)`` and costs ``(R, H + 1)`` (terminal last).
    """
    horizon = u.shape[1]
    states, actions, costs = [x[:, 0]], [], []
    for t in range(horizon):
        act = u[:, t] + alpha[:, None] * k[:, t] + (K[:, t] @ (states[-1] - x[:, t]).unsqueeze(-1)).squeeze(-1)
        nxt, cost = transition(states[-1], act)
        states.append(nxt)
        actions.append(act)
        costs.append(cost)
    costs.append(terminal_cost(states[-1]))
    return torch.stack(states, 1), torch.stack(actions, 1), torch.stack(costs, 1)


def line_search(
    transition: Transition,
    terminal_cost: Callable[[torch.Tensor], torch.Tensor],
    x: torch.Tensor,
    u: torch.Tensor,
    cost: torch.Tensor,
    solution: LQRSolution,
    *,
    max_backtracks: int = 10,
    decay: float = 5.0,
    accept_ratio: float = 0.01,
    steps_per_pass: int = 1,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Backtracking line search over ``alpha = 1, 1/decay, 1/decay^2, ...`` for every candidate.

    A step is accepted when it lowers the total cost and by more than ``accept_ratio`` times the decrease
    the quadratic model predicts, ``-(dJ1 alpha + dJ2 alpha^2)``; each candidate keeps its first accepted
    step, or its old trajectory after ``max_backtracks`` rejections. ``steps_per_pass`` step sizes are tried
    in one batched rollout (the result is the same; more rows per call, fewer sequential calls: worth it
    where a call costs more than its rows).

    Returns:
        ``(x, u, cost, accepted)``: the updated trajectories and ``(N,)`` which candidates moved.
    """
    if max_backtracks < 1 or decay <= 1 or steps_per_pass < 1:
        raise ValueError(f"need max_backtracks >= 1, decay > 1, steps_per_pass >= 1; got {max_backtracks}, {decay}, {steps_per_pass}")
    n = u.shape[0]
    x, u, cost = x.clone(), u.clone(), cost.clone()
    total = cost.sum(-1)
    accepted = torch.zeros(n, dtype=torch.bool, device=u.device)
    alphas = decay ** -torch.arange(max_backtracks, dtype=u.dtype, device=u.device)
    for start in range(0, max_backtracks, steps_per_pass):
        pending = (~accepted).nonzero().squeeze(-1)
        if not len(pending):
            break
        tries = alphas[start : start + steps_per_pass]
        c = len(tries)
        rep = lambda t: t[pending].repeat_interleave(c, 0)  # noqa: E731  rows: candidate-major, step size minor
        alpha = tries.repeat(len(pending))
        new_x, new_u, new_cost = closed_loop_rollout(
            transition, terminal_cost, rep(x), rep(u), rep(solution.K), rep(solution.k), alpha
        )
        predicted = rep(solution.expected_linear) * alpha + rep(solution.expected_quadratic) * alpha**2
        decrease = rep(total) - new_cost.sum(-1)
        ok = ((accept_ratio * -predicted < decrease) & (decrease > 0)).reshape(len(pending), c)
        hit = ok.any(-1)
        first = ok.int().argmax(-1)  # the largest accepted step of each candidate
        chosen = torch.arange(len(pending), device=u.device) * c + first
        winners, chosen = pending[hit], chosen[hit]
        x[winners], u[winners], cost[winners] = new_x[chosen], new_u[chosen], new_cost[chosen]
        accepted[winners] = True
    return x, u, cost, accepted
