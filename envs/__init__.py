"""The MBBL benchmark suite: one :class:`~torchrl_mbrl.envs.definition.EnvDefinition` per environment.

Installed as ``torchrl_mbrl.suite``. To add an environment, write its definition next to the others and
append it to ``DEFINITIONS``; ``make_env``, the reward/termination modules, the ground-truth model and the
Gymnasium registration pick it up from here.
"""
from __future__ import annotations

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

# in the paper's order
DEFINITIONS = (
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
