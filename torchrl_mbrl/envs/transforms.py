"""Observation and action noise, as in MBBL's noisy-environment study (sigma_o, sigma_a), for any TorchRL env;
and the env state that checkpoints carry (RNG streams and, mid-episode, the live episode)."""
from __future__ import annotations

from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs import Compose, EnvBase, TransformedEnv
from torchrl.envs.transforms import Transform

from torchrl_mbrl.seeding import spawn_seeds

__all__ = [
    "ActionNoise",
    "ObservationNoise",
    "NOISE_DISTRIBUTIONS",
    "add_noise",
    "check_noise",
    "env_state_dict",
    "episode_tensordict",
    "load_env_state_dict",
]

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
        # the noisy observation the last step returned (None since a reset): a resumed episode starts from it
        self.last_observation: torch.Tensor | None = None

    # the noise stream (and the observation the agent last saw) travel with state_dict() (checkpoint / resume)
    def get_extra_state(self) -> dict:
        return {"generator": self.noise.get_state(), "last_observation": self.last_observation}

    def set_extra_state(self, state: dict) -> None:
        self.noise.set_state(state["generator"])
        self.last_observation = state.get("last_observation")  # absent from checkpoints before episode resume

    def _apply_transform(self, obs: torch.Tensor) -> torch.Tensor:
        noisy = self.noise.sample_like(obs)
        self.last_observation = noisy.detach().clone()
        return noisy

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        self.last_observation = None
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
    """The state of an env that a checkpoint carries, as plain data (dicts, ints, tensors).

    Entries:
        ``"base"``: the base env's ``state_dict()``: its RNG streams (a :class:`~torchrl_mbrl.envs.DefinitionEnv`'s
            reset RNG, as it was before the reset when saved at an episode start).
        ``"transform"``: for a ``TransformedEnv``, its transforms' ``state_dict()`` (the noise generators, and
            the noisy observation the agent last saw).
        ``"episode"``: only while an episode is in progress (stepped, not done) in an env that can save it (the
            suite's :class:`~torchrl_mbrl.envs.DefinitionEnv`): the live episode, simulator state included
            (:meth:`~torchrl_mbrl.envs.Episode.state_dict`). Absent at an episode start or end, and for other
            envs (Gymnasium, dm_control): a restored env then starts a new episode with a reset.

    Loaded with :func:`load_env_state_dict`, a restored env draws the same initial states and noise as the
    original from that point on and, with ``"episode"``, continues its episode bit for bit.
    """
    base = env.base_env if isinstance(env, TransformedEnv) else env
    state = {"base": base.state_dict()}
    if isinstance(env, TransformedEnv):
        state["transform"] = env.transform.state_dict()
    episode = base.episode_state_dict() if hasattr(base, "episode_state_dict") else None
    if episode is not None:
        state["episode"] = episode
    return state


def load_env_state_dict(env: EnvBase, state: dict) -> bool:
    """Restore what :func:`env_state_dict` saved; whether it held a live episode, now continued.

    Without ``"episode"`` (a state saved at an episode start, from an env that cannot save its episode, or
    written before episodes were saved) only the RNG streams are restored and the caller resets the env,
    which replays the episode that was about to start. With it the env is mid-episode: step it from
    :func:`episode_tensordict` (or the caller's own carried tensordict), not from a reset.

    Raises:
        ValueError: ``"episode"`` given to an env that cannot continue it, or an episode of another environment.
    """
    base = env.base_env if isinstance(env, TransformedEnv) else env
    if "episode" in state and not hasattr(base, "load_episode_state_dict"):
        raise ValueError(f"the state holds a live episode but {type(base).__name__} cannot continue one; "
                         "drop state['episode'] to start a new episode instead")
    base.load_state_dict(state["base"])
    if "transform" in state:
        env.transform.load_state_dict(state["transform"])
    if "episode" not in state:
        return False
    base.load_episode_state_dict(state["episode"])
    return True


def episode_tensordict(env: EnvBase) -> TensorDictBase | None:
    """The tensordict the live episode's next step starts from, as a reset returns it for a new one:
    ``"observation"`` as the agent saw it (with its observation noise) and the done flags (all False);
    ``None`` when no episode is in progress (reset the env instead).

    Entries that other transforms keep in the tensordict (``StepCounter``'s ``step_count``, ``InitTracker``'s
    ``is_init``) are not rebuilt: a caller with such transforms resumes from its own carried tensordict.

    Examples:
        >>> from torchrl_mbrl.suite import make_env
        >>> env = make_env("Pendulum", seed=0, obs_noise=0.1)
        >>> td = env.rollout(3)
        >>> restored = make_env("Pendulum", seed=1, obs_noise=0.1)
        >>> load_env_state_dict(restored, env_state_dict(env))
        True
        >>> bool((episode_tensordict(restored)["observation"] == td["next", "observation"][-1]).all())
        True
    """
    base = env.base_env if isinstance(env, TransformedEnv) else env
    if not getattr(base, "episode_in_progress", False):
        return None
    episode = base.episode
    false = torch.zeros(1, dtype=torch.bool, device=base.device)
    td = TensorDict(
        {"observation": torch.as_tensor(episode.observation.copy(), device=base.device), "done": false,
         "terminated": false.clone(), "truncated": false.clone()},
        batch_size=base.batch_size, device=base.device,
    )
    if isinstance(env, TransformedEnv):
        transforms = env.transform if isinstance(env.transform, Compose) else [env.transform]
        for transform in transforms:  # an ObservationNoise (by duck type: doctests import this module anew)
            seen = getattr(transform, "last_observation", None)
            if seen is not None:
                td.set(transform.in_keys[0], seen.clone().to(base.device))
    return td
