"""The suite's Gymnasium ids (``gymnasium.make("mbbl/HalfCheetah-v0")`` once ``torchrl_mbrl.suite`` is imported)."""
from __future__ import annotations

import gymnasium

from torchrl_mbrl.envs import DefinitionGymnasiumEnv

from .registry import ENV_NAMES, GYMNASIUM_IDS, env_spec

__all__ = ["make_gymnasium_env", "register_gymnasium_envs"]


def make_gymnasium_env(name: str, **kwargs) -> DefinitionGymnasiumEnv:
    """Environment ``name`` with Gymnasium's API (``horizon``, ``termination_grace`` as keywords)."""
    return DefinitionGymnasiumEnv(env_spec(name), **kwargs)


def register_gymnasium_envs() -> None:
    """Register every environment under its id in :data:`GYMNASIUM_IDS` (idempotent)."""
    for name in ENV_NAMES:
        env_id = GYMNASIUM_IDS[name]
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=make_gymnasium_env, kwargs={"name": name})
