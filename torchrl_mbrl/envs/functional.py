"""An environment definition's reward and termination functions as torch modules.

These evaluate exactly the functions the environment uses, batched over any leading dimensions and
differentiable wherever the formula is (indicator bonuses have zero gradient). They follow the callable
contract of :class:`~torchrl_mbrl.envs.ModelEnv`: ``reward(observation, action, next_observation)`` and
``termination(next_observation)``.
"""
from __future__ import annotations

import torch
from torch import nn

from torchrl_mbrl.envs.definition import EnvDefinition, require_definition

__all__ = ["RewardFunction", "TerminationFunction"]


def check_last_dim(tensor: torch.Tensor, size: int, what: str, env: str) -> None:
    if tensor.ndim == 0 or tensor.shape[-1] != size:
        raise ValueError(f"{env}: expected {what} of shape (..., {size}), got {tuple(tensor.shape)}")


class RewardFunction(nn.Module):
    """``r(o_t, a_t)`` of one environment: ``(..., obs_dim), (..., action_dim) -> (..., 1)``.

    Args:
        definition: the environment (the suite's: ``torchrl_mbrl.suite.env_spec(name)``).

    Examples:
        >>> from torchrl_mbrl.suite import env_spec
        >>> reward = RewardFunction(env_spec("HalfCheetah"))
        >>> reward(torch.zeros(5, 17), torch.ones(5, 6)).shape
        torch.Size([5, 1])
    """

    def __init__(self, definition: EnvDefinition):
        super().__init__()
        self.definition = require_definition(definition, "RewardFunction")

    def forward(
        self, observation: torch.Tensor, action: torch.Tensor, next_observation: torch.Tensor | None = None
    ) -> torch.Tensor:
        """The reward of each transition; ``next_observation`` is accepted and unused (MBBL's rewards read
        the start observation)."""
        d = self.definition
        check_last_dim(observation, d.observation_dim, "observation", d.name)
        check_last_dim(action, d.action_dim, "action", d.name)
        reward = d.reward(observation, action, torch)
        return reward.to(observation.dtype).unsqueeze(-1)


class TerminationFunction(nn.Module):
    """``done(o_{t+1})`` of one environment: ``(..., obs_dim) -> (..., 1)`` bool; all False if it never terminates."""

    def __init__(self, definition: EnvDefinition):
        super().__init__()
        self.definition = require_definition(definition, "TerminationFunction")

    def forward(self, next_observation: torch.Tensor) -> torch.Tensor:
        d = self.definition
        check_last_dim(next_observation, d.observation_dim, "observation", d.name)
        if d.termination is None:
            return torch.zeros(next_observation.shape[:-1] + (1,), dtype=torch.bool, device=next_observation.device)
        return d.termination(next_observation, torch).unsqueeze(-1)
