"""The suite as Gymnasium environments (``gymnasium.make("mbbl/HalfCheetah-v0")`` after ``import torchrl_mbrl``)."""
from __future__ import annotations

import gymnasium
import numpy as np

from torchrl_mbrl.envs.registry import ENV_NAMES, GYMNASIUM_IDS, env_spec

__all__ = ["MBBLGymnasiumEnv", "register_gymnasium_envs"]


class MBBLGymnasiumEnv(gymnasium.Env):
    """One environment of the suite with Gymnasium's API; same simulator, reward and termination as :class:`MBBLEnv`.

    Args:
        name: an environment of :data:`~torchrl_mbrl.envs.ENV_NAMES`.
        horizon: transitions per episode (truncation), default the environment's.
    """

    metadata = {"render_modes": []}

    def __init__(self, name: str, horizon: int | None = None):
        self.definition = d = env_spec(name)
        self.horizon = int(horizon or d.horizon)
        self.simulator = d.make_simulator()
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (d.observation_dim,), np.float32)
        self.action_space = gymnasium.spaces.Box(-1.0, 1.0, (d.action_dim,), np.float32)
        self._obs: np.ndarray | None = None
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._obs = self.simulator.reset(self.np_random).astype(np.float32)
        self._t = 0
        return self._obs.copy(), {}

    def step(self, action):
        d = self.definition
        act = np.asarray(action, dtype=np.float64)
        if act.shape != (d.action_dim,):
            raise ValueError(f"{d.name}: expected an action of shape ({d.action_dim},), got {act.shape}")
        reward = float(d.reward(self._obs.astype(np.float64), act, np))
        self._obs = self.simulator.step(act).astype(np.float32)
        terminated = bool(d.termination(self._obs, np)) if d.termination is not None else False
        self._t += 1
        return self._obs.copy(), reward, terminated, self._t >= self.horizon, {}

    def close(self):
        self.simulator.close()


def register_gymnasium_envs() -> None:
    """Register every environment under its id in :data:`~torchrl_mbrl.envs.GYMNASIUM_IDS` (idempotent)."""
    for name in ENV_NAMES:
        env_id = GYMNASIUM_IDS[name]
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=MBBLGymnasiumEnv, kwargs={"name": name})
