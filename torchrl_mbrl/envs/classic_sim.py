"""Classic-control simulators: dynamics written once against an array namespace, run in numpy or torch.

The live episode steps a float64 numpy state; the ground-truth model runs the same functions in torch on
states rebuilt from observations, batched over any leading dimensions and differentiable.
"""
from __future__ import annotations

from typing import Any, Protocol

import numpy as np
import torch

__all__ = ["ClassicDynamics", "ClassicSimulator"]


class ClassicDynamics(Protocol):
    """The physics of one classic-control task. ``xp`` is ``numpy`` or ``torch``; states are ``(..., n)``."""

    def initial_state(self, rng: np.random.Generator) -> np.ndarray: ...

    def step(self, state: Any, action: Any, xp: Any) -> Any: ...

    def observe(self, state: Any, xp: Any) -> Any: ...

    def state_from_obs(self, obs: Any, xp: Any) -> Any: ...


class ClassicSimulator:
    """Live episode and batched ground-truth model of a :class:`ClassicDynamics`."""

    def __init__(self, dynamics: ClassicDynamics):
        self.dynamics = dynamics
        self.state: np.ndarray | None = None

    def reset(self, rng: np.random.Generator) -> np.ndarray:
        self.state = self.dynamics.initial_state(rng)
        return self.dynamics.observe(self.state, np)

    def step(self, action: np.ndarray) -> np.ndarray:
        self.state = self.dynamics.step(self.state, np.asarray(action, dtype=np.float64), np)
        return self.dynamics.observe(self.state, np)

    def state_dict(self) -> dict:
        """The live episode's physical state (a float64 tensor, bit for bit), or ``None`` before a reset."""
        return {"state": None if self.state is None else torch.from_numpy(self.state.copy())}

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` saved: the next :meth:`step` continues that episode."""
        saved = state["state"]
        self.state = None if saved is None else saved.detach().cpu().numpy().astype(np.float64, copy=True)

    def predict(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        d = self.dynamics
        return d.observe(d.step(d.state_from_obs(observation, torch), action, torch), torch)

    def close(self) -> None:
        pass
