"""The suite's one-liners: every generic block of ``torchrl_mbrl.envs``, built from an environment name."""
from __future__ import annotations

import functools
import inspect

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Unbounded
from torchrl.envs import EnvBase

from torchrl_mbrl.envs import (
    DefinitionEnv, GroundTruthDynamics, ModelEnv, RewardFunction, TerminationFunction, add_noise,
)
from torchrl_mbrl.envs.tasks import Task, _register_suite_tasks
from torchrl_mbrl.envs.transforms import check_noise
from torchrl_mbrl.seeding import spawn_seeds

from .registry import DEFINITIONS, env_spec

__all__ = [
    "ground_truth_dynamics",
    "ground_truth_model",
    "imagined_env",
    "make_env",
    "register_tasks",
    "reward_module",
    "termination_module",
]

_ENV_OPTIONS = tuple(p for p in inspect.signature(DefinitionEnv.__init__).parameters if p not in ("self", "definition"))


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
        **options: ``horizon`` (transitions per episode), ``num_threads``, ``termination_grace`` or
            ``grace_rule`` (see :class:`~torchrl_mbrl.envs.Episode`).

    Returns:
        a :class:`~torchrl_mbrl.envs.DefinitionEnv`, wrapped in a ``TransformedEnv`` with the noise
        transforms if any noise is set.

    Raises:
        ValueError: unknown name, negative noise, unknown distribution or unknown option.

    Examples:
        >>> env = make_env("HalfCheetah", seed=0, obs_noise=0.1)
        >>> env.rollout(5)["next", "observation"].shape
        torch.Size([5, 17])
    """
    definition = env_spec(name)
    unknown = sorted(set(options) - set(_ENV_OPTIONS) - {"seed", "device"})
    if unknown:
        raise ValueError(
            f"unknown option(s) {', '.join(map(repr, unknown))} for make_env; valid: seed, obs_noise, "
            f"action_noise, noise_distribution, device, {', '.join(o for o in _ENV_OPTIONS if o not in ('seed', 'device'))}"
        )
    # independent, reproducible streams for the initial states and the noise
    env_seed, noise_seed = (None, None) if seed is None else spawn_seeds(seed, 2)
    check_noise(obs_noise=obs_noise, action_noise=action_noise, noise_distribution=noise_distribution)  # before the simulator
    env = DefinitionEnv(definition, seed=env_seed, device=device, **options)
    return add_noise(env, obs_noise=obs_noise, action_noise=action_noise, noise_distribution=noise_distribution, seed=noise_seed)


def reward_module(
    name: str,
    *,
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
    reward_key: NestedKey = "reward",
) -> TensorDictModule:
    """The reward of environment ``name`` (:class:`~torchrl_mbrl.envs.RewardFunction`) reading
    ``observation_key`` and ``action_key``, writing ``reward_key``.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> td = TensorDict(observation=torch.zeros(4, 3), action=torch.zeros(4, 1), batch_size=[4])
        >>> reward_module("Pendulum")(td)["reward"].shape
        torch.Size([4, 1])
    """
    return TensorDictModule(RewardFunction(env_spec(name)), in_keys=[observation_key, action_key], out_keys=[reward_key])


def termination_module(
    name: str, *, observation_key: NestedKey = "observation", terminated_key: NestedKey = "terminated"
) -> TensorDictModule:
    """The termination rule of environment ``name`` (:class:`~torchrl_mbrl.envs.TerminationFunction`),
    reading the (next) observation at ``observation_key``."""
    return TensorDictModule(TerminationFunction(env_spec(name)), in_keys=[observation_key], out_keys=[terminated_key])


def ground_truth_dynamics(name: str, **kwargs) -> GroundTruthDynamics:
    """The true simulator of environment ``name`` as a batched dynamics model (see
    :class:`~torchrl_mbrl.envs.GroundTruthDynamics` for the options)."""
    return GroundTruthDynamics(env_spec(name), **kwargs)


def ground_truth_model(name: str, *, num_threads: int | None = None) -> TensorDictSequential:
    """Reward, true dynamics and termination in the layout of a collected transition.

    Reads ``"observation"`` and ``"action"``; writes ``("next", "reward")`` (from the start observation),
    ``("next", "observation")`` and ``("next", "terminated")``, the same entries a learned world model
    writes, so planners run on true or learned dynamics alike.
    """
    return TensorDictSequential(
        reward_module(name, reward_key=("next", "reward")),
        ground_truth_dynamics(name, num_threads=num_threads),
        termination_module(name, observation_key=("next", "observation"), terminated_key=("next", "terminated")),
    )


def imagined_env(model: torch.nn.Module, name: str, *, reward: str = "analytic", **kwargs) -> ModelEnv:
    """An :class:`~torchrl_mbrl.envs.ModelEnv` over ``model`` with environment ``name``'s reward,
    termination and specs.

    Args:
        model: the dynamics model (learned ensemble or :func:`ground_truth_dynamics`).
        name: one of :data:`ENV_NAMES`.
        reward: ``"analytic"`` (the suite's reward function) or ``"learned"`` (the model's reward head, as the
            recipes' ``reward=learned``).
        **kwargs: the other options of :class:`~torchrl_mbrl.envs.ModelEnv` (``termination_handling``,
            ``termination_penalty``, ``autocast``, ``start_observations``, ``seed``, ``device``, keys).

    Examples:
        >>> env = imagined_env(ground_truth_dynamics("Pendulum"), "Pendulum")
        >>> env.imagine(torch.zeros(4, 3), torch.zeros(4, 10, 1)).shape
        torch.Size([4])
    """
    if reward not in ("analytic", "learned"):
        raise ValueError(f"unknown reward {reward!r}; valid: analytic, learned")
    d = env_spec(name)
    return ModelEnv(  # the leaf specs are rebuilt on the imagined env's device
        model,
        reward=None if reward == "learned" else RewardFunction(d),
        termination=TerminationFunction(d),  # all False where the env never terminates
        observation_spec=Unbounded((d.observation_dim,), dtype=torch.float32),
        action_spec=Bounded(-1.0, 1.0, (d.action_dim,), dtype=torch.float32),
        **kwargs,
    )


def _build(name: str, *, seed, obs_noise, action_noise, noise_distribution, device, action_repeat, options) -> EnvBase:
    return make_env(name, seed=seed, obs_noise=obs_noise, action_noise=action_noise,
                    noise_distribution=noise_distribution, device=device, **options)


def _task(name: str) -> Task:
    definition = env_spec(name)
    return Task(name=name, kind="suite", horizon=definition.horizon, early_termination=definition.early_termination,
                reward=RewardFunction(definition), termination=TerminationFunction(definition), definition=definition,
                simulator=True, builder=functools.partial(_build, name))


def register_tasks() -> None:
    """Make the suite's names env strings of :func:`~torchrl_mbrl.envs.get_task` (done when the suite is imported)."""
    _register_suite_tasks(_task(d.name) for d in DEFINITIONS)
