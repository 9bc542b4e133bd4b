"""Timing a run: a policy's action selection, for the paper's real-time test (is acting faster than the env's dt?),
and the seconds a run spends in each phase of its loop (acting, model fitting, policy updates, evaluation)."""
from __future__ import annotations

import re
import time
from contextlib import contextmanager
from typing import Iterator

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

__all__ = ["ActionTimer", "PHASES", "PhaseTimer", "TimedBlock"]

#: The phases every recipe's loop is split into (``Run.timed``): the collector's batches (env steps plus the policy
#: or planner), dynamics / GP model fitting, policy, value or actor-critic optimisation (the imagined rollouts it
#: trains on included), and deterministic evaluation episodes (``Run.evaluate``). A recipe may add its own name
#: for work that is none of these (MB-MF's ``"relabelling"``: DAgger's planner labelling visited states).
PHASES = ("acting", "model_fit", "policy_update", "evaluation")
_PHASE_NAME = re.compile(r"[a-z][a-z0-9_]*")


class ActionTimer(TensorDictModuleBase):
    """Wraps a policy (same keys, same outputs) and accumulates the wall-clock seconds of its calls.

    Each call is one action selection for the whole batch it is given (one env step of a collector).
    On CUDA the time includes the synchronisation the collector does anyway when it moves the action
    to the env; asynchronous work still queued is not counted.

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import TensorDictModule
        >>> timer = ActionTimer(TensorDictModule(lambda x: -x, in_keys=["observation"], out_keys=["action"]))
        >>> _ = timer(TensorDict(observation=torch.ones(3)))
        >>> timer.calls, timer.seconds > 0
        (1, True)
        >>> timer.lap() > 0, timer.lap()
        (True, None)
    """

    def __init__(self, policy: TensorDictModuleBase):
        super().__init__()
        self.policy = policy
        self.in_keys = list(policy.in_keys)
        self.out_keys = list(policy.out_keys)
        self.seconds, self.calls = 0.0, 0
        self._lap = (0.0, 0)

    def forward(self, tensordict: TensorDictBase, *args, **kwargs) -> TensorDictBase:
        start = time.perf_counter()
        out = self.policy(tensordict, *args, **kwargs)
        self.seconds += time.perf_counter() - start
        self.calls += 1
        return out

    def reset(self) -> None:
        """Forget every call so far."""
        self.seconds, self.calls = 0.0, 0
        self._lap = (0.0, 0)

    def lap(self) -> float | None:
        """Mean seconds per call since the previous ``lap()`` (None if there was no call), e.g. per batch."""
        seconds, calls = self.seconds - self._lap[0], self.calls - self._lap[1]
        self._lap = (self.seconds, self.calls)
        return seconds / calls if calls else None


class TimedBlock:
    """What a ``with timer.timed(phase) as block:`` yields: ``block.seconds`` is the block's whole span (its
    nested phases included), set when it closes, for the per-batch ``time/*_s`` logs."""

    seconds: float = 0.0


class PhaseTimer:
    """Seconds spent in each named phase, accumulated over ``with timer.timed(phase):`` blocks.

    Phases may nest, and each second is counted once, in the innermost open phase: an evaluation inside a
    timed policy update adds to ``"evaluation"`` only, and the update's total is its own time without it. The
    totals therefore never add up to more than the wall-clock time the blocks span.

    Examples:
        >>> timer, start = PhaseTimer(), time.perf_counter()
        >>> with timer.timed("policy_update") as update:
        ...     time.sleep(0.03)
        ...     with timer.timed("evaluation"):
        ...         time.sleep(0.01)
        >>> span = time.perf_counter() - start
        >>> sorted(timer.seconds), timer.seconds["policy_update"] >= 0.03, sum(timer.seconds.values()) <= span
        (['evaluation', 'policy_update'], True, True)
        >>> update.seconds >= 0.04  # the block's span, its evaluation included
        True
        >>> with timer.timed("Model fit"):
        ...     pass
        Traceback (most recent call last):
        ...
        ValueError: phase names are lowercase words joined by '_' (e.g. model_fit), got 'Model fit'
    """

    def __init__(self, seconds: dict[str, float] | None = None):
        self.seconds: dict[str, float] = dict(seconds or {})
        self._open: list[list] = []  # [phase, start, seconds of the phases nested in it]

    @contextmanager
    def timed(self, phase: str) -> Iterator[TimedBlock]:
        if not isinstance(phase, str) or not _PHASE_NAME.fullmatch(phase):
            raise ValueError(f"phase names are lowercase words joined by '_' (e.g. model_fit), got {phase!r}")
        entry, block = [phase, time.perf_counter(), 0.0], TimedBlock()
        self._open.append(entry)
        try:
            yield block
        finally:
            self._open.pop()
            spent = block.seconds = time.perf_counter() - entry[1]
            self.seconds[phase] = self.seconds.get(phase, 0.0) + spent - entry[2]  # its own time, not its inner phases'
            if self._open:
                self._open[-1][2] += spent

    def state_dict(self) -> dict[str, float]:
        """The totals of the closed blocks (an open block counts once it closes)."""
        return dict(self.seconds)

    def load_state_dict(self, seconds: dict[str, float]) -> None:
        self.seconds = dict(seconds)
