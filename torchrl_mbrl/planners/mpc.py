"""Model-predictive control: a planner module that reads observations and writes actions."""
from __future__ import annotations


import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from torchrl_mbrl.envs.imagined import ImaginedEnv
from torchrl_mbrl.planners.optimizers import CEMOptimizer, RandomShootingOptimizer

__all__ = ["MPCPlanner"]


class MPCPlanner(TensorDictModuleBase):
    """Plan ``horizon`` steps on an :class:`~torchrl_mbrl.envs.ImaginedEnv` and act with the first action.

    The objective of a candidate sequence is its imagined return (the env's reward and termination
    handling), averaged over ``num_particles`` particles; the sampling ``optimizer`` (random shooting or
    CEM) is separate and knows nothing about models. Any batch of observations is planned in one call
    (several environments at once). With ``warm_start`` the previous solution, shifted by one step (the new
    last step at the centre of the bounds), seeds the next solve; :meth:`reset` clears it (call it at
    every episode start, or let an ``"is_init"`` entry, as written by TorchRL's ``InitTracker``, do it).

    Particles whose predictions are deterministic given their ensemble member (``"fixed_model"`` without
    aleatoric sampling, or any deterministic model) repeat each other: the planner then evaluates each
    distinct (candidate, member) pair once and weights it by its particle count, which gives the same
    averaged return at a fraction of the cost (for TS-inf when the particle count is below or a multiple
    of the number of elites, so every candidate's particles meet the same members).

    Args:
        env: the imagined env (learned or ground-truth model).
        optimizer: a :class:`RandomShootingOptimizer` or :class:`CEMOptimizer`.
        horizon: planning horizon H.
        num_particles: particles per candidate.
        warm_start: shift-and-reuse the previous solution (CEM).
        autocast: bfloat16 autocast for the model during planning (None: leave the model's setting).
        seed: seeds the planner's sampling.
        observation_key / action_key: the entries read and written.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_mbrl.envs import GroundTruthDynamics
        >>> env = ImaginedEnv(GroundTruthDynamics("Pendulum"), "Pendulum")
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
        autocast: bool | None = None,
        seed: int | None = None,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
    ):
        super().__init__()
        if horizon < 1 or num_particles < 1:
            raise ValueError(f"need horizon >= 1 and num_particles >= 1, got {horizon} and {num_particles}")
        self.env = env
        self.optimizer = optimizer
        self.horizon, self.num_particles = horizon, num_particles
        self.warm_start, self.autocast = warm_start, autocast
        spec = env.action_spec[env.action_keys[0]] if hasattr(env.action_spec, "keys") else env.action_spec
        self.register_buffer("low", spec.space.low.clone().float())
        self.register_buffer("high", spec.space.high.clone().float())
        self.action_dim = self.low.shape[-1]
        self.generator = None
        if seed is not None:
            self.generator = torch.Generator(device=self.low.device)
            self.generator.manual_seed(seed)
        self._previous: torch.Tensor | None = None
        self.in_keys = [observation_key]
        self.out_keys = [action_key]

    def get_extra_state(self) -> dict:  # the sampling stream and warm start travel with state_dict()
        return {"generator": None if self.generator is None else self.generator.get_state(), "previous": self._previous}

    def set_extra_state(self, state: dict) -> None:
        if state["generator"] is not None and self.generator is not None:
            self.generator.set_state(state["generator"])
        self._previous = state["previous"]

    def reset(self) -> None:
        """Forget the warm start (a new episode)."""
        self._previous = None

    # ---- the objective ------------------------------------------------------------------------------------
    def _dedupe_particles(self) -> tuple[int, torch.Tensor] | None:
        """(distinct particles, their weights) when particles repeat each other, else None."""
        model = self.env.world_model
        if self.num_particles == 1:
            return None
        if not hasattr(model, "assign_members"):  # deterministic simulator: every particle is the same
            return 1, torch.ones(1)
        if model.sample_aleatoric or model.propagation not in ("expectation", "fixed_model"):
            return None
        if model.propagation == "expectation":
            return 1, torch.ones(1)
        # fixed_model: the flattened row r follows member r mod E (assign_members), so every candidate's
        # particles hit the same members only when P < E or E divides P
        members = model.elites.numel()
        if self.num_particles > members and self.num_particles % members:
            return None
        distinct = min(self.num_particles, members)
        return distinct, torch.full((distinct,), 1.0 / distinct)

    def _returns(self, observation: torch.Tensor, candidates: torch.Tensor) -> torch.Tensor:
        """``(*B, D)``, ``(*B, N, H, A) -> (*B, N)`` mean imagined return over particles."""
        n = candidates.shape[-3]
        dedupe = self._dedupe_particles()
        particles = self.num_particles if dedupe is None else dedupe[0]
        lead = observation.shape[:-1]
        obs = observation[..., None, None, :].expand(*lead, n, particles, observation.shape[-1])
        actions = candidates.unsqueeze(-3).expand(*lead, n, particles, *candidates.shape[-2:])
        returns = self.env.imagine(obs, actions)  # (*B, N, P)
        if dedupe is None:
            return returns.mean(-1)
        return (returns * dedupe[1].to(returns)).sum(-1)

    # ---- acting -------------------------------------------------------------------------------------------
    @torch.no_grad()
    def plan(self, observation: torch.Tensor) -> torch.Tensor:
        """The optimised sequence ``(*B, H, A)`` for observations ``(*B, D)`` (updates the warm start)."""
        batch = observation.shape[:-1]
        init = None
        if self.warm_start and self._previous is not None and self._previous.shape[:-2] == batch:
            centre = ((self.low + self.high) / 2).expand(*batch, 1, self.action_dim)
            init = torch.cat([self._previous[..., 1:, :], centre], -2)
        model = self.env.world_model
        previous_autocast = getattr(model, "autocast", None)
        if self.autocast is not None and previous_autocast is not None:
            model.autocast = self.autocast
        try:
            solution = self.optimizer.optimize(
                lambda candidates: self._returns(observation, candidates), tuple(batch), self.horizon,
                self.action_dim, self.low, self.high, init_mean=init, generator=self.generator,
                device=observation.device,
            )
        finally:
            if self.autocast is not None and previous_autocast is not None:
                model.autocast = previous_autocast
        self._previous = solution if self.warm_start else None
        return solution

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        is_init = tensordict.get("is_init", None)
        if is_init is not None and bool(is_init.any()):
            self.reset()
        observation = tensordict.get(self.in_keys[0])
        action = self.plan(observation)[..., 0, :]
        tensordict.set(self.out_keys[0], torch.maximum(torch.minimum(action, self.high), self.low))
        return tensordict
