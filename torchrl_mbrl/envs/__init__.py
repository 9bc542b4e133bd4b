"""The MBBL benchmark suite for TorchRL: environments, their reward/termination modules and true dynamics."""
from __future__ import annotations

import inspect

import torch
from torchrl.envs import Compose, EnvBase, TransformedEnv

from torchrl_mbrl.envs.definition import EnvDefinition
from torchrl_mbrl.envs.functional import RewardFunction, TerminationFunction, reward_module, termination_module
from torchrl_mbrl.envs.ground_truth import GroundTruthDynamics, ground_truth_model
from torchrl_mbrl.envs.imagined import TERMINATION_HANDLING, ImaginedEnv, TerminationHandling
from torchrl_mbrl.envs.gymnasium_env import MBBLGymnasiumEnv, register_gymnasium_envs
from torchrl_mbrl.envs.mbbl_env import MBBLEnv
from torchrl_mbrl.envs.registry import ENV_NAMES, GYMNASIUM_IDS, env_spec
from torchrl_mbrl.envs.transforms import NOISE_DISTRIBUTIONS, ActionNoise, ObservationNoise

__all__ = [
    "ENV_NAMES",
    "GYMNASIUM_IDS",
    "ActionNoise",
    "EnvDefinition",
    "GroundTruthDynamics",
    "ImaginedEnv",
    "MBBLEnv",
    "MBBLGymnasiumEnv",
    "ObservationNoise",
    "RewardFunction",
    "TERMINATION_HANDLING",
    "TerminationFunction",
    "TerminationHandling",
    "env_spec",
    "env_state_dict",
    "load_env_state_dict",
    "ground_truth_model",
    "make_env",
    "reward_module",
    "termination_module",
]

register_gymnasium_envs()

_ENV_OPTIONS = tuple(p for p in inspect.signature(MBBLEnv.__init__).parameters if p not in ("self", "name"))


def make_env(
    name: str,
    *,
    seed: int | None = None,
    obs_noise: float = 0.0,
    action_noise: float = 0.0,
    noise_distribution: str = "uniform",
    device: torch.device | str = "cpu",
    **options,
) -> EnvBase:
    """Build environment ``name`` of the MBBL suite as a TorchRL env.

    Args:
        name: one of :data:`ENV_NAMES`, e.g. ``"HalfCheetah"`` or ``"Hopper-ET"``.
        seed: fixes the initial states and the noise; ``None`` draws fresh entropy.
        obs_noise: sigma_o, noise added to every observation a step returns (not the reset one).
        action_noise: sigma_a, noise added to the action before the simulator and the control cost.
        noise_distribution: ``"uniform"`` (U(-sigma, sigma), MBBL's) or ``"gaussian"`` (N(0, sigma^2)).
        device: where the returned tensors live.
        **options: ``horizon`` (transitions per episode), ``num_threads`` or ``termination_grace`` (see
            :class:`MBBLEnv`).

    Returns:
        an :class:`MBBLEnv`, wrapped in a ``TransformedEnv`` with the noise transforms if any noise is set.

    Raises:
        ValueError: unknown name, negative noise, unknown distribution or unknown option.

    Examples:
        >>> env = make_env("HalfCheetah", seed=0, obs_noise=0.1)
        >>> env.rollout(5)["next", "observation"].shape
        torch.Size([5, 17])
    """
    env_spec(name)
    unknown = sorted(set(options) - set(_ENV_OPTIONS) - {"seed", "device"})
    if unknown:
        raise ValueError(
            f"unknown option(s) {', '.join(map(repr, unknown))} for make_env; valid: seed, obs_noise, "
            f"action_noise, noise_distribution, device, {', '.join(o for o in _ENV_OPTIONS if o not in ('seed', 'device'))}"
        )
    for label, sigma in (("obs_noise", obs_noise), ("action_noise", action_noise)):
        if not isinstance(sigma, (int, float)) or not sigma >= 0 or sigma == float("inf"):
            raise ValueError(f"{label} must be a finite number >= 0, got {sigma!r}")
    if noise_distribution not in NOISE_DISTRIBUTIONS:
        raise ValueError(
            f"unknown noise_distribution {noise_distribution!r}; valid: {', '.join(NOISE_DISTRIBUTIONS)}"
        )
    # independent, reproducible streams for the initial states and each noise source
    env_seed, act_seed, obs_seed = (None, None, None) if seed is None else _spawn_seeds(seed, 3)
    env = MBBLEnv(name, seed=env_seed, device=device, **options)
    transforms = []
    if action_noise > 0:
        transforms.append(ActionNoise(action_noise, noise_distribution, seed=act_seed))
    if obs_noise > 0:
        transforms.append(ObservationNoise(obs_noise, noise_distribution, seed=obs_seed))
    return TransformedEnv(env, Compose(*transforms)) if transforms else env


def env_state_dict(env: EnvBase) -> dict:
    """The RNG streams of an env from :func:`make_env` (its reset RNG and its noise transforms'), so a
    restored env draws the same initial states and noise as the original from that point on."""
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


def _spawn_seeds(seed: int, n: int) -> list[int]:
    import numpy as np

    return [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(n)]
