"""The suite's reward and termination functions as torch modules and TensorDictModules.

These evaluate exactly the functions the environments use, batched over any leading dimensions and
differentiable wherever the formula is (indicator bonuses have zero gradient).
"""
from __future__ import annotations

import torch
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn

from torchrl_mbrl.envs.registry import env_spec

__all__ = ["RewardFunction", "TerminationFunction", "reward_module", "termination_module"]


def _check_last_dim(tensor: torch.Tensor, size: int, what: str, env: str) -> None:
    if tensor.ndim == 0 or tensor.shape[-1] != size:
        raise ValueError(f"{env}: expected {what} of shape (..., {size}), got {tuple(tensor.shape)}")


class RewardFunction(nn.Module):
    """``r(o_t, a_t)`` of one environment: ``(..., obs_dim), (..., action_dim) -> (..., 1)``.

    Args:
        name: an environment of :data:`~torchrl_mbrl.envs.ENV_NAMES`.

    Examples:
        >>> import torch
        >>> reward = RewardFunction("HalfCheetah")
        >>> reward(torch.zeros(5, 17), torch.ones(5, 6)).shape
        torch.Size([5, 1])
    """

    def __init__(self, name: str):
        super().__init__()
        self.definition = env_spec(name)

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        d = self.definition
        _check_last_dim(observation, d.observation_dim, "observation", d.name)
        _check_last_dim(action, d.action_dim, "action", d.name)
        reward = d.reward(observation, action, torch)
        return reward.to(observation.dtype).unsqueeze(-1)


class TerminationFunction(nn.Module):
    """``done(o_{t+1})`` of one environment: ``(..., obs_dim) -> (..., 1)`` bool; all False for non-ET envs."""

    def __init__(self, name: str):
        super().__init__()
        self.definition = env_spec(name)

    def forward(self, next_observation: torch.Tensor) -> torch.Tensor:
        d = self.definition
        _check_last_dim(next_observation, d.observation_dim, "observation", d.name)
        if d.termination is None:
            return torch.zeros(next_observation.shape[:-1] + (1,), dtype=torch.bool, device=next_observation.device)
        return d.termination(next_observation, torch).unsqueeze(-1)


def reward_module(
    name: str,
    *,
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
    reward_key: NestedKey = "reward",
) -> TensorDictModule:
    """:class:`RewardFunction` reading ``observation_key`` and ``action_key``, writing ``reward_key``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict(observation=torch.zeros(4, 3), action=torch.zeros(4, 1), batch_size=[4])
        >>> reward_module("Pendulum")(td)["reward"].shape
        torch.Size([4, 1])
    """
    return TensorDictModule(RewardFunction(name), in_keys=[observation_key, action_key], out_keys=[reward_key])


def termination_module(
    name: str, *, observation_key: NestedKey = "observation", terminated_key: NestedKey = "terminated"
) -> TensorDictModule:
    """:class:`TerminationFunction` reading the (next) observation at ``observation_key``."""
    return TensorDictModule(TerminationFunction(name), in_keys=[observation_key], out_keys=[terminated_key])
