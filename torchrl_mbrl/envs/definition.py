"""What one benchmark environment is: dimensions, horizon, reward, termination and its simulator.

A definition is plain data plus array functions. The reward and termination functions are written once,
against an array namespace ``xp`` (``numpy`` or ``torch``), so the real environment evaluates them in
numpy on its own step while planners and model losses evaluate the very same code in torch, batched and
differentiable. Adding an environment to the suite means writing one :class:`EnvDefinition` in the
top-level ``envs/`` folder (the suite, ``torchrl_mbrl.suite``) and listing it in ``envs/registry.py``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import numpy as np

__all__ = ["EnvDefinition", "Simulator", "RewardFn", "TerminationFn", "require_definition"]

# reward(obs (..., obs_dim), action (..., action_dim), xp) -> (...)
RewardFn = Callable[[Any, Any, Any], Any]
# termination(next_obs (..., obs_dim), xp) -> (...) bool
TerminationFn = Callable[[Any, Any], Any]


class Simulator(Protocol):
    """The true dynamics of one environment, in two forms that share one implementation.

    ``reset``/``step`` drive a single live episode (numpy, float64 internally). ``predict`` is the batched
    ground-truth model: next observations from observations and actions, with the state rebuilt from each
    observation as MBBL's ground-truth planners did.

    A simulator may also have ``state_dict()`` / ``load_state_dict(state)`` (plain data: the full physical state
    of the live episode): a run checkpointed in the middle of an episode then resumes that episode (see
    :func:`~torchrl_mbrl.envs.env_state_dict`); without them a resumed run starts a new one.
    """

    def reset(self, rng: np.random.Generator) -> np.ndarray:
        """Sample an initial state; return its observation (float64, ``(obs_dim,)``)."""

    def step(self, action: np.ndarray) -> np.ndarray:
        """Apply one agent action (``(action_dim,)``, in the agent's [-1, 1] scale); return the next obs."""

    def predict(self, observation, action):
        """Batched next observations, ``(B, obs_dim)`` and ``(B, action_dim)`` torch tensors -> ``(B, obs_dim)``."""


@dataclass(frozen=True)
class EnvDefinition:
    """One environment of the benchmark suite.

    Attributes:
        name: the paper's name, e.g. ``"HalfCheetah"``.
        observation_dim: size of the flat float32 observation.
        action_dim: size of the action; every action dimension is bounded to [-1, 1].
        horizon: transitions per episode; the episode is truncated there.
        dt: simulated seconds per transition (physics timestep x frame skip).
        early_termination: whether the episode may end before the horizon (the -ET variants).
        reward: ``r(o_t, a_t, xp)``, the reward of a transition from its start observation and action.
        termination: ``done(o_{t+1}, xp)`` on the new observation, or ``None`` if the env never terminates.
        reward_formula: the reward as text.
        termination_formula: the termination rule as text.
        make_simulator: builds a fresh :class:`Simulator`; keyword arguments are simulator options.
        base: what the physics is built on.
        original_task: the task name in the original MBBL code.
        deviations: where this environment deliberately differs from the original MBBL code.
    """

    name: str
    observation_dim: int
    action_dim: int
    horizon: int
    dt: float
    early_termination: bool
    reward: RewardFn
    termination: TerminationFn | None
    reward_formula: str
    termination_formula: str
    make_simulator: Callable[..., Simulator]
    base: str
    original_task: str
    deviations: tuple[str, ...] = field(default_factory=tuple)

    def describe(self) -> str:
        """A short human-readable summary, as printed in the README's environment table."""
        end = self.termination_formula if self.early_termination else "none (truncated at the horizon)"
        return (
            f"{self.name}: obs {self.observation_dim}, action {self.action_dim}, horizon {self.horizon}, "
            f"dt {self.dt:g}; reward {self.reward_formula}; termination {end}"
        )


def require_definition(definition: Any, what: str) -> EnvDefinition:
    """``definition`` if it is an :class:`EnvDefinition`, else a ``TypeError`` that says how to get one."""
    if not isinstance(definition, EnvDefinition):
        raise TypeError(
            f"{what} takes an EnvDefinition, got {definition!r}; for an MBBL env by name use "
            "torchrl_mbrl.suite.env_spec(name) (or the suite's one-liners: make_env, reward_module, "
            "ground_truth_dynamics, imagined_env)"
        )
    return definition
