"""iLQG as a model-predictive controller: iterative LQR through a dynamics model's derivatives.

At every env step each of ``num_trajectories`` candidate action sequences is improved by ``iterations``
rounds of: linearise the dynamics and quadratise the cost along the candidate, a damped Riccati backward
pass, and a closed-loop forward pass with backtracking line search. The lowest-cost candidate's first action
is executed; the candidates are kept, shifted by one step, for the next env step, and redrawn uniformly at an
episode start (and wherever the warm start went non-finite). The model is anything with
``predict(observation, action)``: the true simulator (MBBL's setting) or a learned ensemble (differentiated by
autograd).
"""
from __future__ import annotations

import logging
import time
import warnings
from collections import defaultdict
from typing import Callable

import torch
from tensordict.utils import NestedKey
from torchrl.envs import EnvBase

from torchrl_mbrl.envs.derivatives import linearization_method, linearize, model_dtype, quadratize_reward
from torchrl_mbrl.envs.model_protocol import DynamicsModel
from torchrl_mbrl.planners.base import PlannerBase
from torchrl_mbrl.planners.lqr import DampingSchedule, closed_loop_rollout, line_search, lqr_backward

__all__ = ["ILQRPlanner"]

log = logging.getLogger(__name__)

PHASES = ("linearize", "quadratize", "backward", "forward")


class ILQRPlanner(PlannerBase):
    """Plan with iLQG on ``model`` and ``reward``; reads the observation, writes the action (the contract of
    :class:`~torchrl_mbrl.planners.PlannerBase`).

    The cost is ``-reward(o_t, a_t)`` per step plus the terminal cost ``-reward(o_H, 0)``; candidate actions
    are not clipped while planning (the model clips what its simulator clips), the reward is expanded at the
    candidate's action clipped to the bounds (where a reward that clips its action still has curvature), and
    the executed action is clipped to the bounds. Defaults are MBBL's ``ilqr_config.py`` with the paper's 10 candidates and
    the line-search cap of its scripts (10 backtracks).

    A model that predicts NaN or inf for some candidates makes their cost non-finite: they rank last, are
    counted (``nonfinite_candidates`` of ``evaluated_candidates``, warned once) and redrawn at the next env step
    instead of being warm-started. A row whose every candidate runs into non-finite values acts on the one that
    stays finite longest; a row where none has a finite first step (a model NaN everywhere) raises ``ValueError``.

    iLQG needs the derivatives of the dynamics and of the reward, which an env's ``step`` does not offer, so the
    planner takes the model and the reward themselves, not an env: for the project's
    :class:`~torchrl_mbrl.envs.ModelEnv`, its ``world_model`` and a ``reward(observation, action)``; for a
    TorchRL model env, a module with ``predict`` over the same network. An env, or anything without
    ``predict``, raises ``TypeError`` (:class:`~torchrl_mbrl.planners.MPCPlanner` plans on any model env).

    Args:
        model: dynamics with ``predict(observation, action) -> next_observation`` (a
            :class:`~torchrl_mbrl.envs.model_protocol.DynamicsModel`), differentiable in torch or through
            finite differences (``linearization``).
        reward: ``r(observation, action) -> (..., 1)`` (or ``(...)``), differentiable (the suite's
            :class:`~torchrl_mbrl.envs.RewardFunction`).
        action_spec: a bounded spec: candidates are drawn uniformly within it, actions clipped to it.
        horizon: planning depth H.
        iterations: backward/forward rounds per env step.
        num_trajectories: candidates, each optimised independently (all in one batch).
        max_backtracks / backtrack_decay / accept_ratio: the line search (:func:`~torchrl_mbrl.planners.lqr.line_search`).
        damping: the :class:`~torchrl_mbrl.planners.lqr.DampingSchedule`.
        initial_multiplier: the damping multiplier at an episode start. MBBL's episode reset assigned its
            initial damping (0.1) to the multiplier (and 1.0, the multiplier's, to the damping, which every
            plan lowers to 0.1 at once): 0.1 reproduces that; 1.0 is Tassa's rule.
        backward_budget: Riccati ticks (steps plus restarts) per backward pass; MBBL's loop stopped after 9,
            so only the last 9 steps of its horizon were optimised. ``None``: the whole horizon.
        linearization: ``"auto"``, ``"autograd"``, ``"fd"`` or ``"mjd"`` (:func:`~torchrl_mbrl.envs.derivatives.linearize`).
        fd_eps: the finite-difference step (MBBL: 1e-6).
        steps_per_pass: line-search step sizes tried per batched rollout (same result; fewer sequential calls).
        dtype: planning precision; default float64 for a model without parameters (the ground truth, where
            finite differences need it), else the model's parameter dtype.
        seed: seeds the candidates' initial draws.
        observation_key / action_key / is_init_key: the entries read and written (``is_init`` optional: the
            rows that start an episode get fresh candidates).

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_mbrl.envs import RewardFunction
        >>> from torchrl_mbrl.suite import env_spec, ground_truth_dynamics, make_env
        >>> spec = make_env("Pendulum").action_spec
        >>> planner = ILQRPlanner(ground_truth_dynamics("Pendulum"), RewardFunction(env_spec("Pendulum")), spec,
        ...                       horizon=5, iterations=2, num_trajectories=3, seed=0)
        >>> planner(TensorDict(observation=torch.tensor([[1.0, 0.0, 0.0]]), batch_size=[1]))["action"].shape
        torch.Size([1, 1])
    """

    def __init__(
        self,
        model,
        reward: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
        action_spec,
        *,
        horizon: int = 20,
        iterations: int = 10,
        num_trajectories: int = 10,
        max_backtracks: int = 10,
        backtrack_decay: float = 5.0,
        accept_ratio: float = 0.01,
        damping: DampingSchedule | None = None,
        initial_multiplier: float = 0.1,
        backward_budget: int | None = None,
        linearization: str = "auto",
        fd_eps: float = 1e-6,
        steps_per_pass: int = 1,
        dtype: torch.dtype | None = None,
        seed: int | None = None,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        is_init_key: NestedKey = "is_init",
    ):
        for name, value, low in (("horizon", horizon, 1), ("iterations", iterations, 0), ("num_trajectories", num_trajectories, 1),
                                 ("max_backtracks", max_backtracks, 1), ("steps_per_pass", steps_per_pass, 1)):
            if value < low:
                raise ValueError(f"{name} must be >= {low}, got {value}")
        if backtrack_decay <= 1 or accept_ratio < 0 or fd_eps <= 0 or initial_multiplier <= 0:
            raise ValueError(f"need backtrack_decay > 1, accept_ratio >= 0, fd_eps > 0, initial_multiplier > 0; got "
                             f"{backtrack_decay}, {accept_ratio}, {fd_eps}, {initial_multiplier}")
        if backward_budget is not None and backward_budget < 1:
            raise ValueError(f"backward_budget must be >= 1 or None, got {backward_budget}")
        if isinstance(model, EnvBase) or not isinstance(model, DynamicsModel):
            got = f"{type(model).__name__} (a TorchRL env: its step offers no derivatives)" if isinstance(model, EnvBase) \
                else f"{type(model).__name__} (no predict method)"
            raise TypeError(
                "ILQRPlanner differentiates a dynamics model: pass model= with predict(observation, action) -> "
                f"next_observation (a DynamicsModel, e.g. a ModelEnv's world_model) and a differentiable "
                f"reward(observation, action), got {got}; MPCPlanner plans on an env"
            )
        linearization = linearization_method(model, linearization)  # fails early on an impossible choice
        dtype = dtype or model_dtype(model)
        super().__init__(action_spec, dtype=dtype, seed=seed, observation_key=observation_key,
                         action_key=action_key, is_init_key=is_init_key)
        self.dtype = dtype
        self.model, self.reward = model, reward
        self.linearization = linearization
        self.horizon, self.iterations, self.num_trajectories = horizon, iterations, num_trajectories
        self.max_backtracks, self.backtrack_decay, self.accept_ratio = max_backtracks, backtrack_decay, accept_ratio
        self.damping = damping or DampingSchedule()
        self.initial_multiplier, self.backward_budget = initial_multiplier, backward_budget
        self.fd_eps, self.steps_per_pass = fd_eps, steps_per_pass
        self._actions: torch.Tensor | None = None  # (B, N, H, A) candidates, kept between env steps
        self._mu: torch.Tensor | None = None  # (B, N) damping and its multiplier
        self._multiplier: torch.Tensor | None = None
        self.timings: dict[str, float] = defaultdict(float)  # seconds per phase since the last reset_timings()
        self.accepted_steps = 0  # line searches that moved a candidate, of attempted_steps
        self.attempted_steps = 0
        self.nonfinite_candidates = 0  # planned candidates whose cost was NaN or inf, of evaluated_candidates
        self.evaluated_candidates = 0

    # ---- state ------------------------------------------------------------------------------------------
    def plan_state(self) -> dict:
        return {"actions": self._actions, "mu": self._mu, "multiplier": self._multiplier}

    def load_plan_state(self, state: dict) -> None:
        self._actions, self._mu, self._multiplier = state["actions"], state["mu"], state["multiplier"]

    def reset(self) -> None:
        """Forget the candidates (a new episode for every row)."""
        self._actions = self._mu = self._multiplier = None

    def reset_timings(self) -> dict[str, float]:
        """The seconds spent per phase (``linearize``, ``quadratize``, ``backward``, ``forward``) since the
        last call, and start counting afresh."""
        out = {phase: self.timings.get(phase, 0.0) for phase in PHASES}
        self.timings = defaultdict(float)
        return out

    def _draw(self, shape: tuple[int, ...], device) -> torch.Tensor:
        noise = torch.rand(*shape, self.horizon, self.action_dim, generator=self.generator_on(device), device=device,
                           dtype=self.dtype)
        return self.low + (self.high - self.low) * noise

    def _candidates(self, batch: int, new_episode: torch.Tensor | None, device) -> torch.Tensor:
        """The warm-started candidates ``(batch, N, H, A)``: shifted by one step (the first action wraps to the
        end, as MBBL's ``np.roll``), fresh draws for new episodes; also prepares the damping state."""
        n = self.num_trajectories
        fresh_mu = torch.full((batch, n), self.damping.initial, dtype=self.dtype, device=device)
        fresh_mult = torch.full((batch, n), self.initial_multiplier, dtype=self.dtype, device=device)
        if self._actions is None or self._actions.shape[0] != batch:
            actions, mu, mult = self._draw((batch, n), device), fresh_mu, fresh_mult
        else:
            actions = torch.roll(self._actions.to(device), -1, dims=-2)
            mu, mult = self._mu.to(device), self._multiplier.to(device)
            if new_episode is not None and bool(new_episode.any()):
                rows = new_episode.reshape(batch).to(device)
                actions = torch.where(rows[:, None, None, None], self._draw((batch, n), device), actions)
                mu, mult = torch.where(rows[:, None], fresh_mu, mu), torch.where(rows[:, None], fresh_mult, mult)
        # a candidate that went non-finite (a model NaN on its path) can never be accepted again: redraw it
        broken = ~(torch.isfinite(actions).flatten(-2).all(-1) & torch.isfinite(mu) & torch.isfinite(mult))
        if bool(broken.any()):
            log.debug("ILQRPlanner: %d of %d warm-started candidates were non-finite; redrawn", int(broken.sum()), broken.numel())
            actions = torch.where(broken[..., None, None], self._draw((batch, n), device), actions)
            mu, mult = torch.where(broken, fresh_mu, mu), torch.where(broken, fresh_mult, mult)
        self._mu, self._multiplier = torch.clamp(mu, max=self.damping.initial), mult
        return actions

    def _best(self, cost: torch.Tensor) -> torch.Tensor:
        """The index ``(B,)`` of each row's best candidate, from the per-step costs ``(B, N, H + 1)``: the lowest
        total among the finite ones; where a row has none (a model hole along every candidate's future), the
        one that stays finite longest, by its cost so far. Non-finite candidates are counted (warned once); a
        row where no candidate's first step is finite raises."""
        finite_steps = torch.isfinite(cost).cumprod(-1).sum(-1)  # (B, N): the finite prefix of each candidate
        broken = int((finite_steps < cost.shape[-1]).sum())
        if broken and not self.nonfinite_candidates:
            warnings.warn(
                f"ILQRPlanner: {broken} of {finite_steps.numel()} candidate costs are non-finite (NaN or inf): the "
                f"model ({type(self.model).__name__}) or the reward predicts non-finite values along them; they rank "
                "last and are redrawn (counted in nonfinite_candidates, warned once)", RuntimeWarning, stacklevel=3,
            )
        self.nonfinite_candidates += broken
        self.evaluated_candidates += finite_steps.numel()
        longest = finite_steps.max(-1, keepdim=True).values
        # step 1's cost is the first that needs the model's prediction (of the executed action's outcome)
        hopeless = longest.squeeze(-1) < 2
        if bool(hopeless.any()):
            raise ValueError(
                f"ILQRPlanner: all {cost.shape[-2]} candidate costs are non-finite (NaN or inf) from the first step for "
                f"{int(hopeless.sum())} of {cost.shape[0]} start states: the model ({type(self.model).__name__}) or the "
                "reward predicts non-finite values there"
            )
        steps = torch.arange(cost.shape[-1], device=cost.device)
        so_far = torch.where(steps < finite_steps.unsqueeze(-1), cost, torch.zeros_like(cost)).sum(-1)
        return torch.where(finite_steps == longest, so_far, torch.full_like(so_far, float("inf"))).argmin(-1)

    # ---- the cost ---------------------------------------------------------------------------------------
    def _transition(self, obs: torch.Tensor, act: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        nxt = self.model.predict(obs, act).to(self.dtype)
        return nxt, -self.reward(obs, act).reshape(obs.shape[0]).to(self.dtype)

    def _terminal_cost(self, obs: torch.Tensor) -> torch.Tensor:
        zero = torch.zeros(obs.shape[0], self.action_dim, dtype=obs.dtype, device=obs.device)
        return -self.reward(obs, zero).reshape(obs.shape[0]).to(self.dtype)

    def _tick(self, phase: str, start: float) -> float:
        now = time.perf_counter()
        self.timings[phase] += now - start
        return now

    # ---- planning ---------------------------------------------------------------------------------------
    @torch.no_grad()
    def plan(self, observation: torch.Tensor, *, new_episode: torch.Tensor | None = None) -> torch.Tensor:
        """The best candidate's action sequence ``(*B, H, A)`` for observations ``(*B, D)`` (updates the
        warm start); ``new_episode`` (bool, ``(*B,)``) marks rows that get fresh candidates.

        Raises:
            ValueError: no candidate of some row has a finite first step (the model predicts NaN or inf for
                the outcome of every candidate's first action).
        """
        lead, d = observation.shape[:-1], observation.shape[-1]
        batch, n, h, a = int(torch.Size(lead).numel()), self.num_trajectories, self.horizon, self.action_dim
        device = observation.device
        start = time.perf_counter()
        u = self._candidates(batch, new_episode, device).reshape(batch * n, h, a)
        mu, mult = self._mu.reshape(-1), self._multiplier.reshape(-1)
        x0 = observation.reshape(batch, 1, d).to(self.dtype).expand(batch, n, d).reshape(batch * n, 1, d)
        rows = batch * n
        # the nominal trajectories of the shifted candidates
        x, u, cost = closed_loop_rollout(self._transition, self._terminal_cost, x0.expand(rows, h + 1, d), u,
                                         torch.zeros(rows, h, a, d, dtype=self.dtype, device=device),
                                         torch.zeros(rows, h, a, dtype=self.dtype, device=device),
                                         torch.zeros(rows, dtype=self.dtype, device=device))
        start = self._tick("forward", start)
        for _ in range(self.iterations):
            lin = linearize(self.model, x[:, :h], u, method=self.linearization, eps=self.fd_eps)
            start = self._tick("linearize", start)
            with torch.enable_grad():
                # expanded at the nearest in-bounds action: a reward that clips its action (Pendulum's torque)
                # is flat outside the bounds, which leaves the Riccati pass no action curvature
                step = quadratize_reward(self.reward, x[:, :h], torch.maximum(torch.minimum(u, self.high), self.low))
                final = quadratize_reward(self.reward, x[:, h], torch.zeros(rows, a, dtype=self.dtype, device=device))
            start = self._tick("quadratize", start)
            solution = lqr_backward(
                lin.fx.to(self.dtype), lin.fu.to(self.dtype),
                -torch.cat([step.rx, final.rx.unsqueeze(1)], 1), -step.ru,
                -torch.cat([step.rxx, final.rxx.unsqueeze(1)], 1), -step.ruu, -step.rux,
                damping=mu, multiplier=mult, schedule=self.damping, step_budget=self.backward_budget,
            )
            start = self._tick("backward", start)
            x, u, cost, accepted = line_search(
                self._transition, self._terminal_cost, x, u, cost, solution, max_backtracks=self.max_backtracks,
                decay=self.backtrack_decay, accept_ratio=self.accept_ratio, steps_per_pass=self.steps_per_pass,
            )
            mu, mult = self.damping.update(solution.damping, solution.multiplier, accepted)
            self.accepted_steps += int(accepted.sum())
            self.attempted_steps += rows
            start = self._tick("forward", start)
        # kept even if non-finite (the next plan redraws those candidates), so a caller that survives a
        # refused plan resumes from a clean warm start
        self._mu, self._multiplier = mu.reshape(batch, n), mult.reshape(batch, n)
        self._actions = u.reshape(batch, n, h, a)
        best = self._best(cost.reshape(batch, n, h + 1))
        return self._actions[torch.arange(batch, device=device), best].reshape(*lead, h, a)
