"""Observation and action noise, as in MBBL's noisy-environment study (sigma_o, sigma_a), for any TorchRL env;
and the env state (RNG streams) that checkpoints carry."""
from __future__ import annotations

from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs import Compose, EnvBase, TransformedEnv
from torchrl.envs.transforms import Transform

from torchrl_mbrl.seeding import spawn_seeds

__all__ = ["ActionNoise", "ObservationNoise", "NOISE_DISTRIBUTIONS", "add_noise", "check_noise", "env_state_dict", "load_env_state_dict"]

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


def add_noise(
    env: EnvBase,
    *,
    obs_noise: float = 0.0,
    action_noise: float = 0.0,
    noise_distribution: NoiseDistribution = "uniform",
    seed: int | None = None,
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
) -> EnvBase:
    """``env`` with :class:`ActionNoise` and :class:`ObservationNoise` (each only if its sigma is > 0), each
    from its own stream spawned from ``seed``; ``env`` itself if both are 0.

    Raises:
        ValueError: a negative or non-finite sigma, or an unknown distribution (naming the valid ones).
    """
    check_noise(obs_noise=obs_noise, action_noise=action_noise, noise_distribution=noise_distribution)
    act_seed, obs_seed = (None, None) if seed is None else spawn_seeds(seed, 2)
    transforms = []
    if action_noise > 0:
        transforms.append(ActionNoise(action_noise, noise_distribution, seed=act_seed, action_key=action_key))
    if obs_noise > 0:
        transforms.append(ObservationNoise(obs_noise, noise_distribution, seed=obs_seed, observation_key=observation_key))
    return TransformedEnv(env, Compose(*transforms)) if transforms else env


def check_noise(*, obs_noise: float, action_noise: float, noise_distribution: str) -> None:
    """Raise ``ValueError`` naming a negative or non-finite sigma, or an unknown distribution."""
    for label, sigma in (("obs_noise", obs_noise), ("action_noise", action_noise)):
        if not isinstance(sigma, (int, float)) or not sigma >= 0 or sigma == float("inf"):
            raise ValueError(f"{label} must be a finite number >= 0, got {sigma!r}")
    if noise_distribution not in NOISE_DISTRIBUTIONS:
        raise ValueError(f"unknown noise_distribution {noise_distribution!r}; valid: {', '.join(NOISE_DISTRIBUTIONS)}")


def env_state_dict(env: EnvBase) -> dict:
    """The RNG streams of an env (its own ``state_dict()`` and, for a ``TransformedEnv``, its transforms'),
    so a restored env draws the same initial states and noise as the original from that point on."""
    base = env.base_env if isinstance(env, TransformedEnv) else env
    state = {"base": base.state_dict()}
    if isinstance(env, TransformedEnv):
        state["transform"] = env.transform.state_dict()
    return state


def load_env_state_dict(env: EnvBase, state: dict) -> None:
    """Restore what :func:`env_state_dict` saved."""
    base = env.base_env if isinstance(env, TransformedEnv) else env
    base.load_state_dict(state["base"])
    if "transform" in state:
        env.transform.load_state_dict(state["transform"])
