"""Imagined rollouts: a TorchRL env over any dynamics model plus the suite's reward and termination."""
from __future__ import annotations

import inspect
from typing import Literal, get_args

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs.model_based import ModelBasedEnvBase

from torchrl_mbrl.envs.functional import RewardFunction, TerminationFunction
from torchrl_mbrl.envs.registry import env_spec

__all__ = ["TERMINATION_HANDLING", "ImaginedEnv", "TerminationHandling"]

TerminationHandling = Literal["ignore", "mask", "penalty"]
TERMINATION_HANDLING: tuple[str, ...] = get_args(TerminationHandling)


class ImaginedEnv(ModelBasedEnvBase):
    """Rollouts of a dynamics model, rewarded and terminated exactly as suite environment ``name``.

    ``model`` is anything with ``predict(observation, action) -> next_observation`` over leading batch
    dimensions: a learned :class:`~torchrl_mbrl.modules.EnsembleWorldModel` or the true simulator,
    :class:`~torchrl_mbrl.envs.GroundTruthDynamics`. Models with ``assign_members`` (the ensemble) get a
    per-row ``"member_index"`` at reset, carried through the rollout (TS-inf).

    The env is unbatched, so it takes any batch (population x particles): reset it with a TensorDict of
    start observations, e.g. ``env.reset(TensorDict(observation=obs, batch_size=obs.shape[:-1]))``. Without
    one, starts are drawn from ``start_observations`` (or zeros). Rollouts run the full ``max_steps`` for
    every row (finished rows are never reset) and are differentiable end to end.

    Early termination in imagination (the paper's appendix schemes; ``termination``):

    * ``"ignore"``: never terminates (schemes A and D);
    * ``"mask"``: a row is done from the first step whose next observation is terminal; the reward of that
      step counts and later rewards are 0 (scheme C; MBBL's CEM);
    * ``"penalty"``: never terminates; every step into a terminal observation gets
      ``-termination_penalty`` (scheme B; PETS's ET configs subtract the alive bonus, 1).

    :meth:`imagine` is the tensor-level fast path planners use: the same math without TensorDicts.

    Args:
        model: the dynamics model.
        name: the suite env whose reward, termination and specs apply.
        termination: one of :data:`TERMINATION_HANDLING`.
        termination_penalty: the penalty of ``"penalty"``.
        start_observations: ``(M, obs_dim)`` pool that argument-less resets draw from.
        seed: seeds the draws from ``start_observations``.
        device: where specs and outputs live (default: the model's parameters' device, else CPU).

    Examples:
        >>> from torchrl_mbrl.envs import GroundTruthDynamics
        >>> env = ImaginedEnv(GroundTruthDynamics("Pendulum"), "Pendulum")
        >>> start = TensorDict(observation=torch.tensor([[1.0, 0.0, 0.0]]).expand(8, 3), batch_size=[8])
        >>> env.rollout(10, auto_reset=False, tensordict=env.reset(start))["next", "reward"].shape
        torch.Size([8, 10, 1])
    """

    def __init__(
        self,
        model: torch.nn.Module,
        name: str,
        *,
        termination: TerminationHandling = "ignore",
        termination_penalty: float = 1.0,
        start_observations: torch.Tensor | None = None,
        seed: int | None = None,
        device: torch.device | str | None = None,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        member_key: NestedKey = "member_index",
    ):
        if termination not in TERMINATION_HANDLING:
            raise ValueError(f"unknown termination {termination!r}; valid: {', '.join(TERMINATION_HANDLING)}")
        if device is None:
            param = next(iter(model.parameters()), None)
            device = param.device if param is not None else torch.device("cpu")
        super().__init__(model, device=device)
        self.definition = d = env_spec(name)
        self.reward_fn = RewardFunction(name)
        self.termination_fn = TerminationFunction(name)
        self.termination = termination
        self.termination_penalty = float(termination_penalty)
        self._uses_members = hasattr(model, "assign_members")
        self._takes_members = "members" in inspect.signature(model.predict).parameters
        self._obs_key, self._act_key, self._member_key = observation_key, action_key, member_key
        if start_observations is not None and start_observations.shape[-1:] != (d.observation_dim,):
            raise ValueError(
                f"{name}: start_observations must be (M, {d.observation_dim}), got {tuple(start_observations.shape)}"
            )
        self.start_observations = None if start_observations is None else start_observations.reshape(-1, d.observation_dim)
        self._generator = torch.Generator()
        if seed is not None:
            self._generator.manual_seed(seed)
        obs_spec = {observation_key: Unbounded((d.observation_dim,), dtype=torch.float32, device=self.device)}
        if self._uses_members:
            obs_spec[member_key] = Unbounded((), dtype=torch.long, device=self.device)
        self.observation_spec = Composite(obs_spec, device=self.device)
        self.action_spec = Composite(
            {action_key: Bounded(-1.0, 1.0, (d.action_dim,), dtype=torch.float32, device=self.device)}, device=self.device
        )
        self.reward_spec = Unbounded((1,), dtype=torch.float32, device=self.device)
        flag = Categorical(2, (1,), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(done=flag, terminated=flag.clone(), truncated=flag.clone(), device=self.device)

    # ---- the TorchRL contract -----------------------------------------------------------------------------
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        batch = tensordict.batch_size if tensordict is not None else torch.Size([])
        obs = None if tensordict is None else tensordict.get(self._obs_key, None)
        if obs is None:
            obs = self._draw_starts(batch)
        out = TensorDict({self._obs_key: obs.to(self.device)}, batch_size=batch, device=self.device)
        if self._uses_members:
            out.set(self._member_key, self.world_model.assign_members(batch, device=self.device))
        zeros = torch.zeros((*batch, 1), dtype=torch.bool, device=self.device)
        out.update({"done": zeros, "terminated": zeros.clone(), "truncated": zeros.clone()})
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(self._obs_key)
        action = tensordict.get(self._act_key)
        members = tensordict.get(self._member_key, None) if self._uses_members else None
        prev = tensordict.get("terminated", None)
        next_obs, reward, terminated = self._transition(obs, action, members, prev)
        out = TensorDict(
            {
                self._obs_key: next_obs,
                "reward": reward,
                "terminated": terminated,
                "done": terminated.clone(),
                "truncated": torch.zeros_like(terminated),
            },
            batch_size=tensordict.batch_size,
            device=self.device,
        )
        if members is not None:
            out.set(self._member_key, members)
        return out

    def maybe_reset(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict  # imagined rows run to max_steps; "mask" keeps finished rows done

    def rollout(self, max_steps: int, policy=None, *args, break_when_any_done: bool = False, **kwargs):
        """``EnvBase.rollout`` that, by default, runs every row for ``max_steps`` (see the class doc)."""
        return super().rollout(max_steps, policy, *args, break_when_any_done=break_when_any_done, **kwargs)

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self._generator.manual_seed(seed)

    # ---- the tensor-level fast path -----------------------------------------------------------------------
    def imagine(
        self,
        observation: torch.Tensor,
        actions: torch.Tensor,
        *,
        gamma: float = 1.0,
        return_trajectory: bool = False,
    ) -> torch.Tensor | tuple[torch.Tensor, TensorDict]:
        """Returns of open-loop action sequences from start observations.

        Args:
            observation: ``(*B, obs_dim)`` start observations.
            actions: ``(*B, H, action_dim)`` action sequences.
            gamma: discount of the summed rewards.
            return_trajectory: also return a TensorDict of batch ``(*B, H)`` with ``observation``,
                ``("next", "observation")``, ``action``, ``("next", "reward")``, ``("next", "terminated")``.

        Returns:
            ``(*B,)`` returns (sum over steps of ``gamma^t r_t`` under the termination handling), and the
            trajectory if asked for.
        """
        d = self.definition
        batch = observation.shape[:-1]
        if actions.shape[:-2] != batch or actions.shape[-1] != d.action_dim:
            raise ValueError(
                f"expected actions of shape {(*batch, 'H', d.action_dim)} for observations {tuple(observation.shape)}, "
                f"got {tuple(actions.shape)}"
            )
        members = self.world_model.assign_members(batch, device=observation.device) if self._uses_members else None
        horizon = actions.shape[-2]
        obs, terminated = observation, None
        returns = observation.new_zeros(batch)
        record = [] if return_trajectory else None
        discount = 1.0
        # one autocast region for the whole horizon, so the weights are cast to bfloat16 once, not per step
        with torch.autocast(observation.device.type, dtype=torch.bfloat16, enabled=getattr(self.world_model, "autocast", False)):
            for t in range(horizon):
                action = actions[..., t, :]
                next_obs, reward, terminated = self._transition(obs, action, members, terminated)
                returns = returns + discount * reward.squeeze(-1)
                discount *= gamma
                if record is not None:
                    record.append((obs, action, next_obs, reward, terminated))
                obs = next_obs
        if record is None:
            return returns
        o, a, n, r, term = (torch.stack(x, dim=len(batch)) for x in zip(*record))
        trajectory = TensorDict(
            {"observation": o, "action": a, "next": {"observation": n, "reward": r, "terminated": term}},
            batch_size=(*batch, horizon),
        )
        return returns, trajectory

    # ---- shared math --------------------------------------------------------------------------------------
    def _transition(self, obs, action, members, prev_terminated):
        if self._takes_members:
            next_obs = self.world_model.predict(obs, action, members=members)
        else:
            next_obs = self.world_model.predict(obs, action)
        reward = self.reward_fn(obs, action)
        if self.termination == "ignore":
            return next_obs, reward, torch.zeros(reward.shape, dtype=torch.bool, device=reward.device)
        hit = self.termination_fn(next_obs)
        if self.termination == "penalty":
            return next_obs, reward - self.termination_penalty * hit.to(reward.dtype), torch.zeros_like(hit)
        if prev_terminated is None:
            return next_obs, reward, hit
        return next_obs, reward * (~prev_terminated).to(reward.dtype), prev_terminated | hit

    def _draw_starts(self, batch: torch.Size) -> torch.Tensor:
        d = self.definition
        if self.start_observations is None:
            return torch.zeros((*batch, d.observation_dim), device=self.device)
        idx = torch.randint(self.start_observations.shape[0], tuple(batch), generator=self._generator)
        return self.start_observations[idx].to(self.device)
