"""Model-predictive control: a planner module that reads observations and writes actions."""
from __future__ import annotations

import warnings

import torch
from tensordict.utils import NestedKey

from torchrl_mbrl.envs.imagined import ImaginedEnv
from torchrl_mbrl.planners.base import PlannerBase
from torchrl_mbrl.planners.optimizers import CEMOptimizer, RandomShootingOptimizer

__all__ = ["MPCPlanner"]


class MPCPlanner(PlannerBase):
    """Plan ``horizon`` steps on an :class:`~torchrl_mbrl.envs.ImaginedEnv` and act with the first action.

    The objective of a candidate sequence is its imagined return (the env's reward and termination
    handling), averaged over ``num_particles`` particles; the sampling ``optimizer`` (random shooting or
    CEM) is separate and knows nothing about models. Any batch of observations is planned in one call
    (several environments at once). With ``warm_start`` the previous solution, shifted by one step (the new
    last step at the centre of the bounds), seeds the next solve; :meth:`reset` clears it (call it at
    every episode start), and an ``"is_init"`` entry, as written by TorchRL's ``InitTracker``, clears it for
    the rows that start an episode.

    When the model says its particles repeat each other (its ``distinct_particles``, e.g. an ensemble's
    ``"fixed_model"`` without aleatoric sampling, or the true simulator), the planner evaluates each
    distinct particle once, weighted, which gives the same averaged return at a fraction of the cost.
    Candidates whose imagined return is not finite (a model that is NaN somewhere) rank lowest; the planner
    counts them (``nonfinite_returns`` of ``evaluated_returns``) and warns once, and a plan whose every
    candidate is non-finite raises ``ValueError`` instead of acting.
    Every random draw of a plan (the optimiser's samples and the model's TS-1 members and noise) comes from
    the planner's generator, so ``seed`` fixes planning. Reduced precision is the env's ``autocast``.

    Args:
        env: the imagined env (learned or ground-truth model).
        optimizer: a :class:`RandomShootingOptimizer` or :class:`CEMOptimizer`.
        horizon: planning horizon H.
        num_particles: particles per candidate.
        warm_start: shift-and-reuse the previous solution (CEM).
        seed: seeds the planner's generator (``None``: the global RNG).
        observation_key / action_key: the entries read and written.
        is_init_key: the optional entry flagging the rows that start an episode (in ``optional_in_keys``).

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_mbrl.suite import ground_truth_dynamics, imagined_env
        >>> env = imagined_env(ground_truth_dynamics("Pendulum"), "Pendulum")
        >>> planner = MPCPlanner(env, CEMOptimizer(population=100, num_elites=10), horizon=10)
        >>> planner(TensorDict(observation=torch.tensor([[1.0, 0.0, 0.0]]), batch_size=[1]))["action"].shape
        torch.Size([1, 1])
    """

    def __init__(
        self,
        env: ImaginedEnv,
        optimizer: CEMOptimizer | RandomShootingOptimizer,
        *,
        horizon: int = 30,
        num_particles: int = 1,
        warm_start: bool = True,
        seed: int | None = None,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        is_init_key: NestedKey = "is_init",
    ):
        if horizon < 1 or num_particles < 1:
            raise ValueError(f"need horizon >= 1 and num_particles >= 1, got {horizon} and {num_particles}")
        super().__init__(env.action_spec, seed=seed, observation_key=observation_key, action_key=action_key,
                         is_init_key=is_init_key)
        self.env = env
        self.optimizer = optimizer
        self.horizon, self.num_particles = horizon, num_particles
        self.warm_start = warm_start
        self._previous: torch.Tensor | None = None
        self.nonfinite_returns = 0  # candidate returns that were NaN or inf, of evaluated_returns
        self.evaluated_returns = 0

    def plan_state(self) -> dict:
        return {"previous": self._previous}

    def load_plan_state(self, state: dict) -> None:
        self._previous = state["previous"]

    def reset(self) -> None:
        """Forget the warm start (a new episode)."""
        self._previous = None

    # ---- the objective ------------------------------------------------------------------------------------
    def _distinct_particles(self) -> torch.Tensor | None:
        """The model's weights of distinct particles (its documented contract), or None: evaluate all."""
        if self.num_particles == 1:
            return None
        return self.env.distinct_particles(self.num_particles)

    def _returns(self, observation: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        """``(*B, D)``, ``(*B, N, H, A) -> (*B, N)`` mean imagined return over particles (the last batch
        dimension of the imagined rollouts, as ``distinct_particles`` expects)."""
        n = candidates.shape[-3]
        weights = self._distinct_particles()
        particles = self.num_particles if weights is None else weights.numel()
        lead = observation.shape[:-1]
        obs = observation[..., None, None, :].expand(*lead, n, particles, observation.shape[-1])
        actions = candidates.unsqueeze(-3).expand(*lead, n, particles, *candidates.shape[-2:])
        returns = self.env.imagine(obs, actions, generator=self.generator_on(observation.device))  # (*B, N, P)
        returns = returns.mean(-1) if weights is None else (returns * weights.to(returns)).sum(-1)
        self._count_nonfinite(returns)
        return returns

    def _count_nonfinite(self, returns: torch.Tensor) -> None:
        bad = int((~torch.isfinite(returns)).sum())
        if bad and not self.nonfinite_returns:
            warnings.warn(
                f"MPCPlanner: {bad} of {returns.numel()} candidate returns are non-finite (NaN or inf): the model "
                "predicts non-finite values for some actions; they rank lowest (counted in nonfinite_returns, "
                "warned once)", RuntimeWarning, stacklevel=3,
            )
        self.nonfinite_returns += bad
        self.evaluated_returns += returns.numel()

    # ---- acting -------------------------------------------------------------------------------------------
    @torch.no_grad()
    def plan(self, observation: torch.Tensor, *, new_episode: torch.Tensor | None = None) -> torch.Tensor:
        """The optimised sequence ``(*B, H, A)`` for observations ``(*B, D)`` (updates the warm start).

        ``new_episode`` (bool, ``(*B,)``) marks rows whose warm start is dropped: they start from the
        centre of the bounds, the other rows from their shifted previous solution."""
        batch = observation.shape[:-1]
        init = None
        if self.warm_start and self._previous is not None and self._previous.shape[:-2] == batch:
            centre = ((self.low + self.high) / 2).expand(*batch, 1, self.action_dim)
            init = torch.cat([self._previous[..., 1:, :], centre], -2)
            if new_episode is not None:
                fresh = new_episode.reshape(*batch, 1, 1).to(init.device)
                init = torch.where(fresh, centre.expand_as(init), init)
        solution = self.optimizer.optimize(
            lambda candidates: self._returns(observation, candidates), tuple(batch), self.horizon,
            self.action_dim, self.low, self.high, init_mean=init, generator=self.generator_on(observation.device),
            device=observation.device,
        )
        self._previous = solution if self.warm_start else None
        return solution
