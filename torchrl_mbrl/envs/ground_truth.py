"""The true simulator of an environment definition as a batched world model (for GT-RS, GT-CEM and iLQG)."""
from __future__ import annotations

from typing import Literal, get_args

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

from torchrl_mbrl.envs.definition import EnvDefinition, require_definition
from torchrl_mbrl.envs.functional import check_last_dim

__all__ = ["GT_PROTOCOLS", "GroundTruthDynamics", "GroundTruthProtocol"]

GroundTruthProtocol = Literal["per_transition", "whole_sequence"]
GT_PROTOCOLS: tuple[str, ...] = get_args(GroundTruthProtocol)


class GroundTruthDynamics(TensorDictModuleBase):
    """Next observations from the true simulator, for any batch of (observation, action) pairs.

    The simulator state is rebuilt from each observation as MBBL's ground-truth planners did (unobserved
    root coordinates set to 0; MuJoCo warm starts not restored), then advanced by one transition. MuJoCo
    environments run all rows on a thread pool through ``mujoco.rollout`` (each action held for
    ``frame_skip`` physics steps) and are not differentiable; classic-control environments run their
    dynamics vectorised in torch and are.

    Args:
        definition: the environment (the suite's: ``torchrl_mbrl.suite.env_spec(name)``).
        num_threads: MuJoCo rollout threads (default: all cores).
        protocol: how :meth:`~torchrl_mbrl.envs.ModelEnv.imagine` (the planners' path) simulates an
            open-loop action sequence. ``"per_transition"`` (MBBL's): every transition from the observation
            before it, one simulator call per step. ``"whole_sequence"``: the state rebuilt from the start
            observation once, then the whole sequence simulated as one live episode would step it, warm start
            carried (:meth:`predict_sequence`; one ``mujoco.rollout`` call of H x frame_skip physics steps for
            plain qpos/qvel observations). The two differ where the solver's warm start changes contact
            forces. :meth:`predict` is per transition either way.
        observation_key / action_key: the entries read.
        next_observation_key: the entry written, ``("next", "observation")`` by default.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_mbrl.suite import env_spec
        >>> model = GroundTruthDynamics(env_spec("Pendulum"))
        >>> td = TensorDict(observation=torch.tensor([[1.0, 0.0, 0.0]]), action=torch.zeros(1, 1), batch_size=[1])
        >>> model(td)["next", "observation"].shape
        torch.Size([1, 3])
    """

    def __init__(
        self,
        definition: EnvDefinition,
        *,
        num_threads: int | None = None,
        protocol: GroundTruthProtocol = "per_transition",
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        next_observation_key: NestedKey = ("next", "observation"),
    ):
        super().__init__()
        if protocol not in GT_PROTOCOLS:
            raise ValueError(f"unknown protocol {protocol!r}; valid: {', '.join(GT_PROTOCOLS)}")
        self.definition = require_definition(definition, "GroundTruthDynamics")
        self.protocol = protocol
        self.simulator = self.definition.make_simulator(num_threads=num_threads)
        self.in_keys = [observation_key, action_key]
        self.out_keys = [next_observation_key]

    def predict(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """``(..., obs_dim), (..., action_dim) -> (..., obs_dim)``; the leading dimensions must match."""
        d = self.definition
        check_last_dim(observation, d.observation_dim, "observation", d.name)
        check_last_dim(action, d.action_dim, "action", d.name)
        if observation.shape[:-1] != action.shape[:-1]:
            raise ValueError(
                f"{d.name}: observation batch {tuple(observation.shape[:-1])} and action batch "
                f"{tuple(action.shape[:-1])} differ"
            )
        lead = observation.shape[:-1]
        obs = observation.reshape(-1, d.observation_dim)
        act = action.reshape(-1, d.action_dim)
        if obs.dtype == torch.float32:
            # classic dynamics in float64 like the live episode; MuJoCo runs in float64 anyway
            nxt = self.simulator.predict(obs.double(), act.double()).to(observation.dtype)
        else:
            nxt = self.simulator.predict(obs, act)
        return nxt.reshape(*lead, d.observation_dim)

    def predict_sequence(self, observation: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``(..., obs_dim), (..., H, action_dim) -> (..., H, obs_dim)``: the observation after each transition
        of an open-loop sequence, the state rebuilt from the start observation only (see ``protocol``).
        Classic-control states are their observations, so there it is :meth:`predict` step by step."""
        d = self.definition
        check_last_dim(observation, d.observation_dim, "observation", d.name)
        check_last_dim(actions, d.action_dim, "action", d.name)
        if actions.dim() < 2 or observation.shape[:-1] != actions.shape[:-2]:
            raise ValueError(
                f"{d.name}: expected actions of shape {(*observation.shape[:-1], 'H', d.action_dim)} for "
                f"observations {tuple(observation.shape)}, got {tuple(actions.shape)}"
            )
        lead, horizon = observation.shape[:-1], actions.shape[-2]
        obs = observation.reshape(-1, d.observation_dim)
        act = actions.reshape(-1, horizon, d.action_dim)
        if not hasattr(self.simulator, "predict_sequence"):
            steps = []
            for t in range(horizon):
                obs = self.predict(obs, act[:, t])
                steps.append(obs)
            return torch.stack(steps, 1).reshape(*lead, horizon, d.observation_dim)
        nxt = self.simulator.predict_sequence(obs, act).to(observation.dtype)
        return nxt.reshape(*lead, horizon, d.observation_dim)

    @property
    def simulates_sequences(self) -> bool:
        """Whether ``imagine`` should call :meth:`predict_sequence` once instead of :meth:`predict` per step."""
        return self.protocol == "whole_sequence"

    @property
    def differentiable(self) -> bool:
        """Whether :meth:`predict` is torch all the way (classic control), so autograd gives its Jacobians;
        MuJoCo runs in C and needs finite differences."""
        return not hasattr(self.simulator, "predict_numpy")

    def distinct_particles(self, num_particles: int) -> torch.Tensor:
        """The simulator is deterministic: particles of one candidate all repeat the first (see
        :meth:`~torchrl_mbrl.modules.EnsembleWorldModel.distinct_particles` for the contract)."""
        return torch.ones(1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs_key, act_key = self.in_keys
        tensordict.set(self.out_keys[0], self.predict(tensordict.get(obs_key), tensordict.get(act_key)))
        return tensordict

