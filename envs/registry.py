"""The suite's environments by the paper's names, in the paper's order."""
from __future__ import annotations

from collections.abc import Iterator

from torchrl_mbrl.envs.definition import EnvDefinition
from torchrl_mbrl.envs.tasks import get_task, task_problem

from .classic import ACROBOT, CARTPOLE, MOUNTAIN_CAR, PENDULUM
from .locomotion import (
    ANT,
    ANT_ET,
    HALF_CHEETAH,
    HOPPER,
    HOPPER_ET,
    HUMANOID_ET,
    SLIM_HUMANOID,
    SLIM_HUMANOID_ET,
    SWIMMER,
    SWIMMER_V0,
    WALKER,
    WALKER_ET,
)
from .mujoco_control import INVERTED_PENDULUM, REACHER

__all__ = ["DEFINITIONS", "ENV_NAMES", "GYMNASIUM_IDS", "env_spec", "episode_budget_problems"]

# in the paper's order
DEFINITIONS: tuple[EnvDefinition, ...] = (
    PENDULUM,
    INVERTED_PENDULUM,
    ACROBOT,
    CARTPOLE,
    MOUNTAIN_CAR,
    REACHER,
    HALF_CHEETAH,
    SWIMMER_V0,
    SWIMMER,
    ANT,
    ANT_ET,
    WALKER,
    WALKER_ET,
    HOPPER,
    HOPPER_ET,
    SLIM_HUMANOID,
    SLIM_HUMANOID_ET,
    HUMANOID_ET,
)

_BY_NAME: dict[str, EnvDefinition] = {d.name: d for d in DEFINITIONS}

#: The 18 environments, named and ordered as in the paper.
ENV_NAMES: tuple[str, ...] = tuple(_BY_NAME)

# "Swimmer-v0" (gym's original swimmer) and "Swimmer" (the fixed one) must not collide with Gymnasium's
# "-vN" version suffix, so neither gets the id "mbbl/Swimmer-v0".
_GYM_NAME_OVERRIDES = {"Swimmer-v0": "SwimmerV0", "Swimmer": "FixedSwimmer"}

#: Gymnasium id of every environment, e.g. ``"mbbl/HalfCheetah-v0"``.
GYMNASIUM_IDS: dict[str, str] = {n: f"mbbl/{_GYM_NAME_OVERRIDES.get(n, n)}-v0" for n in ENV_NAMES}


def env_spec(name: str) -> EnvDefinition:
    """The definition of environment ``name``: dimensions, horizon, dt, ET flag, reward and termination.

    Raises:
        ValueError: if ``name`` is not one of :data:`ENV_NAMES`.
    """
    try:
        return _BY_NAME[name]
    except (KeyError, TypeError):
        raise ValueError(f"unknown environment {name!r}; valid names: {', '.join(ENV_NAMES)}") from None


def episode_budget_problems(name: str, total_steps: int, action_repeat: int = 1) -> Iterator[str]:
    """A recipe setting's relation: the problem (one line) with a budget shorter than one episode of the env
    ``name`` (any env string, :meth:`~torchrl_mbrl.envs.Task.budget_problem`), in which no episode would be recorded
    and the paper's metric would have nothing to average. Nothing for an env whose episodes may end sooner (an -ET
    env, a Gymnasium id), nor for a name that is not an env.

    Examples:
        >>> list(episode_budget_problems("HalfCheetah", 200))
        ['total_steps=200: less than one HalfCheetah episode (1000 steps); no episode would be recorded']
        >>> list(episode_budget_problems("Hopper-ET", 200)), list(episode_budget_problems("Pendulum", 200))
        ([], [])
    """
    if task_problem(name) is None and (problem := get_task(name).budget_problem(total_steps, action_repeat)):
        yield problem
