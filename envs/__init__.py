"""The MBBL benchmark suite: its 18 environments by name, on the generic blocks of ``torchrl_mbrl.envs``.

Installed as ``torchrl_mbrl.suite`` (the definitions live in the repository's top-level ``envs/`` folder).
The dependency runs one way: this package imports the generic library, nothing generic imports it.
Importing it registers the suite's Gymnasium ids (``mbbl/<Name>-v0``) and its names as env strings of
:func:`torchrl_mbrl.envs.get_task`.

To add an environment, write its :class:`~torchrl_mbrl.envs.EnvDefinition` next to the others and append
it to ``registry.DEFINITIONS``; every factory here and the Gymnasium registration pick it up.
"""
from __future__ import annotations

from .factories import (
    ground_truth_dynamics, ground_truth_model, imagined_env, make_env, register_tasks, reward_module,
    termination_module,
)
from .gym_registration import make_gymnasium_env, register_gymnasium_envs
from .registry import DEFINITIONS, ENV_NAMES, GYMNASIUM_IDS, env_spec, episode_budget_problems

__all__ = [
    "DEFINITIONS",
    "ENV_NAMES",
    "GYMNASIUM_IDS",
    "env_spec",
    "episode_budget_problems",
    "ground_truth_dynamics",
    "ground_truth_model",
    "imagined_env",
    "make_env",
    "make_gymnasium_env",
    "register_gymnasium_envs",
    "register_tasks",
    "reward_module",
    "termination_module",
]

register_gymnasium_envs()
register_tasks()
