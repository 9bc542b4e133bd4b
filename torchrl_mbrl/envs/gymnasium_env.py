"""An :class:`~torchrl_mbrl.envs.EnvDefinition` as a Gymnasium env (the suite registers its ids with it)."""
from __future__ import annotations

import gymnasium
import numpy as np

from torchrl_mbrl.envs.definition import EnvDefinition
from torchrl_mbrl.envs.episode import Episode

__all__ = ["DefinitionGymnasiumEnv"]


class DefinitionGymnasiumEnv(gymnasium.Env):
    """One environment definition with Gymnasium's API: the same :class:`~torchrl_mbrl.envs.Episode` (simulator,
    reward, termination, grace and horizon) as :class:`~torchrl_mbrl.envs.DefinitionEnv`.

    Args:
        definition: the environment.
        horizon / termination_grace / grace_rule: see :class:`~torchrl_mbrl.envs.Episode`.
    """

    metadata = {"render_modes": []}

    def __init__(self, definition: EnvDefinition, horizon: int | None = None, termination_grace: int = 0,
                 grace_rule: str = "first"):
        self.definition = d = definition
        self.episode = Episode(d, horizon=horizon, termination_grace=termination_grace, grace_rule=grace_rule)
        self.horizon = self.episode.horizon
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (d.observation_dim,), np.float32)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (d.action_dim,), np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        return self.episode.reset(self.np_random).copy(), {}

    def step(self, action):
        obs, reward, terminated, truncated = self.episode.step(np.asarray(action, dtype=np.float64))
        return obs.copy(), reward, terminated, truncated, {}

    def close(self):
        self.episode.close()
