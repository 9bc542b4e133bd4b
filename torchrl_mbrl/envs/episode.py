"""One live episode of an :class:`~torchrl_mbrl.envs.EnvDefinition`: the step rule both env APIs share.

The TorchRL env (:class:`~torchrl_mbrl.envs.DefinitionEnv`) and the Gymnasium env
(:class:`~torchrl_mbrl.envs.DefinitionGymnasiumEnv`) differ only in how they package tensors; the reward,
the termination rule, its grace period and the horizon live here once.
"""
from __future__ import annotations

import numpy as np
import torch

from torchrl_mbrl.envs.definition import EnvDefinition, require_definition

__all__ = ["GRACE_RULES", "Episode"]

GRACE_RULES = ("first", "consecutive")


class Episode:
    """Steps a definition's simulator and applies its reward, termination and horizon.

    Args:
        definition: the environment.
        horizon: transitions per episode (truncation), default the definition's.
        termination_grace: steps an early-terminating episode goes on past its termination (the paper's
            scheme E, tau); 0 ends it at the first terminal observation.
        grace_rule: how the grace counts. ``"first"``: the episode ends ``termination_grace`` steps after the
            first terminal observation, whatever follows (MBBL's ``delayed_walker.py`` counter, which never
            resets). ``"consecutive"``: it ends once the observation has been terminal for
            ``termination_grace + 1`` steps in a row, so an agent that recovers goes on.
        num_threads: simulator option (threads of the MuJoCo ground-truth model built on it).

    Examples:
        >>> from torchrl_mbrl.suite import env_spec
        >>> episode = Episode(env_spec("CartPole"))
        >>> obs = episode.reset(np.random.default_rng(0))
        >>> obs.dtype, len(episode.step(np.zeros(1)))
        (dtype('float32'), 4)
    """

    def __init__(
        self,
        definition: EnvDefinition,
        *,
        horizon: int | None = None,
        termination_grace: int = 0,
        grace_rule: str = "first",
        num_threads: int | None = None,
    ):
        require_definition(definition, "Episode")
        if horizon is not None and (not isinstance(horizon, (int, np.integer)) or horizon < 1):
            raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
        if not isinstance(termination_grace, (int, np.integer)) or termination_grace < 0:
            raise ValueError(f"termination_grace must be an integer >= 0, got {termination_grace!r}")
        if termination_grace and definition.termination is None:
            raise ValueError(
                f"termination_grace needs an early-terminating env (an -ET variant); {definition.name} never terminates"
            )
        if grace_rule not in GRACE_RULES:
            raise ValueError(f"unknown grace_rule {grace_rule!r}; valid: {', '.join(GRACE_RULES)}")
        self.definition = definition
        self.horizon = int(horizon or definition.horizon)
        self.termination_grace = int(termination_grace)
        self.grace_rule = grace_rule
        self.simulator = definition.make_simulator(num_threads=num_threads)
        self.observation: np.ndarray | None = None  # the last float32 observation
        self.t = 0
        self._terminated_at: int | None = None  # the step at which the termination rule first fired
        self._terminal_run = 0  # terminal observations in a row, up to now
        self.done = False  # the last step ended the episode (terminated or truncated)

    @property
    def in_progress(self) -> bool:
        """Whether an episode has taken at least one step and not ended: a state saved now resumes it."""
        return self.t > 0 and not self.done

    def reset(self, rng: np.random.Generator) -> np.ndarray:
        """Start an episode from the definition's initial-state distribution; the float32 observation."""
        self.observation = self.simulator.reset(rng).astype(np.float32)
        self.t = 0
        self._terminated_at = None
        self._terminal_run = 0
        self.done = False
        return self.observation

    def step(self, action: np.ndarray, observation: np.ndarray | None = None) -> tuple[np.ndarray, float, bool, bool]:
        """Apply ``action``; ``(next observation, reward, terminated, truncated)``.

        The reward is ``r(observation, action)``, from ``observation`` when given (what the agent saw, noisy
        under observation noise, as MBBL computed it) or else the episode's own last observation.
        """
        d = self.definition
        act = np.asarray(action, dtype=np.float64)
        if act.shape != (d.action_dim,):
            raise ValueError(f"{d.name}: expected an action of shape ({d.action_dim},), got {act.shape}")
        if not np.isfinite(act).all():  # it would poison the simulator state for the rest of the episode
            raise ValueError(f"{d.name}: the action holds non-finite values {act.tolist()}; actions must be finite")
        start = self.observation if observation is None else observation
        reward = float(d.reward(np.asarray(start, dtype=np.float64), act, np))
        self.observation = self.simulator.step(act).astype(np.float32)
        self.t += 1
        # judged on the float32 observation the agent (and the termination module) sees
        terminal = d.termination is not None and bool(d.termination(self.observation, np))
        if terminal and self._terminated_at is None:
            self._terminated_at = self.t
        self._terminal_run = self._terminal_run + 1 if terminal else 0
        if self.grace_rule == "consecutive":
            terminated = self._terminal_run > self.termination_grace
        else:
            terminated = self._terminated_at is not None and self.t - self._terminated_at >= self.termination_grace
        truncated = self.t >= self.horizon
        self.done = terminated or truncated
        return self.observation, reward, terminated, truncated

    # The live episode as plain data (ints, tensors, dicts: it reads back with torch.load(weights_only=True)):
    # loaded into an Episode of the same definition and options, its next steps equal the original's bit for bit.
    def state_dict(self) -> dict:
        """The episode's counters, termination bookkeeping, last observation and full simulator state."""
        return {
            "env": self.definition.name,
            "t": self.t,
            "terminated_at": self._terminated_at,
            "terminal_run": self._terminal_run,
            "done": self.done,
            "observation": None if self.observation is None else torch.from_numpy(self.observation.copy()),
            "simulator": self.simulator.state_dict(),
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore what :meth:`state_dict` saved; the next :meth:`step` continues that episode.

        Raises:
            ValueError: the state is an episode of another environment.
        """
        if state["env"] != self.definition.name:
            raise ValueError(f"the saved episode is of {state['env']}, this env is {self.definition.name}: "
                             "load it into an env of the same name")
        self.simulator.load_state_dict(state["simulator"])
        observation = state["observation"]
        self.observation = None if observation is None else observation.detach().cpu().numpy().astype(np.float32)
        self.t, self._terminal_run, self.done = int(state["t"]), int(state["terminal_run"]), bool(state["done"])
        self._terminated_at = None if state["terminated_at"] is None else int(state["terminated_at"])

    def close(self) -> None:
        self.simulator.close()
