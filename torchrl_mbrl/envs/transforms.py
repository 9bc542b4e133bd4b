"""Observation and action noise, as in MBBL's noisy-environment study (sigma_o, sigma_a)."""
from __future__ import annotations

from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs.transforms import Transform

__all__ = ["ActionNoise", "ObservationNoise", "NOISE_DISTRIBUTIONS"]

NOISE_DISTRIBUTIONS = ("uniform", "gaussian")
NoiseDistribution = Literal["uniform", "gaussian"]


class _Noise:
    """i.i.d. noise per element: U(-sigma, sigma) (MBBL's choice) or N(0, sigma^2), from its own generator."""

    def __init__(self, sigma: float, distribution: str, seed: int | None):
        if not (isinstance(sigma, (int, float)) and sigma >= 0 and sigma == sigma and sigma != float("inf")):
            raise ValueError(f"noise sigma must be a finite number >= 0, got {sigma!r}")
        if distribution not in NOISE_DISTRIBUTIONS:
            raise ValueError(f"unknown noise distribution {distribution!r}; valid: {', '.join(NOISE_DISTRIBUTIONS)}")
        self.sigma, self.distribution = float(sigma), distribution
        self.generator = torch.Generator()
        self.set_seed(seed)

    def set_seed(self, seed: int | None) -> None:
        if seed is None:
            self.generator.seed()
        else:
            self.generator.manual_seed(int(seed))

    def get_state(self) -> torch.Tensor:
        return self.generator.get_state()

    def set_state(self, state: torch.Tensor) -> None:
        self.generator.set_state(state)

    def sample_like(self, x: torch.Tensor) -> torch.Tensor:
        if self.distribution == "uniform":
            eps = torch.rand(x.shape, generator=self.generator, dtype=x.dtype).mul_(2).sub_(1)
        else:
            eps = torch.randn(x.shape, generator=self.generator, dtype=x.dtype)
        return x + self.sigma * eps.to(x.device)


class ActionNoise(Transform):
    """Adds noise to the action before it reaches the environment.

    The noisy action is what the simulator applies and what the control cost is computed on (not re-clipped),
    while the agent's action is what stays in the rollout, as in MBBL's noisy variants.

    Args:
        sigma: noise scale: the half-width of the uniform noise, or the standard deviation of the Gaussian.
        distribution: ``"uniform"`` (default, MBBL's) or ``"gaussian"``.
        seed: seeds this transform's own generator.
        action_key: the action entry.
    """

    def __init__(
        self,
        sigma: float,
        distribution: NoiseDistribution = "uniform",
        *,
        seed: int | None = None,
        action_key: NestedKey = "action",
    ):
        super().__init__(in_keys=[], out_keys=[], in_keys_inv=[action_key], out_keys_inv=[action_key])
        self.noise = _Noise(sigma, distribution, seed)

    def get_extra_state(self) -> dict:  # the noise stream travels with state_dict() (checkpoint / resume)
        return {"generator": self.noise.get_state()}

    def set_extra_state(self, state: dict) -> None:
        self.noise.set_state(state["generator"])

    def _inv_apply_transform(self, action: torch.Tensor) -> torch.Tensor:
        return self.noise.sample_like(action)


class ObservationNoise(Transform):
    """Adds noise to every observation a step returns; the reset observation stays clean (as MBBL's).

    Because the environment computes the reward from the observation the agent saw, rewards are then
    computed from noisy observations, as in the original code.

    Args:
        sigma: noise scale (half-width of the uniform noise, or standard deviation of the Gaussian).
        distribution: ``"uniform"`` (default, MBBL's) or ``"gaussian"``.
        seed: seeds this transform's own generator.
        observation_key: the observation entry.
    """

    def __init__(
        self,
        sigma: float,
        distribution: NoiseDistribution = "uniform",
        *,
        seed: int | None = None,
        observation_key: NestedKey = "observation",
    ):
        super().__init__(in_keys=[observation_key], out_keys=[observation_key])
        self.noise = _Noise(sigma, distribution, seed)

    def get_extra_state(self) -> dict:  # the noise stream travels with state_dict() (checkpoint / resume)
        return {"generator": self.noise.get_state()}

    def set_extra_state(self, state: dict) -> None:
        self.noise.set_state(state["generator"])

    def _apply_transform(self, obs: torch.Tensor) -> torch.Tensor:
        return self.noise.sample_like(obs)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return tensordict_reset
