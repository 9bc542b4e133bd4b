"""Timing a run: a policy's action selection, for the paper's real-time test (is acting faster than the env's dt?),
and the seconds a run spends in each phase of its loop (acting, model fitting, policy updates, evaluation)."""
from __future__ import annotations

import math
import re
import time
from contextlib import contextmanager
from typing import Iterator

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

from torchrl_mbrl.progress import report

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
    to the env; asynchronous work still queued is not counted. ``progress``: a phase name under which each call
    reports its env steps (``torchrl_mbrl.progress.report(progress, steps=...)``, what a run's progress bar moves
    by between batches); None: no report.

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

    def __init__(self, policy: TensorDictModuleBase, *, progress: str | None = None):
        super().__init__()
        self.policy = policy
        self.in_keys = list(policy.in_keys)
        self.optional_in_keys = list(getattr(policy, "optional_in_keys", []))
        self.out_keys = list(policy.out_keys)
        self.seconds, self.calls = 0.0, 0
        self._lap = (0.0, 0)
        self.progress = progress  # a name, not a callback: a collector may deep-copy its policy

    def forward(self, tensordict: TensorDictBase, *args, **kwargs) -> TensorDictBase:
        start = time.perf_counter()
        out = self.policy(tensordict, *args, **kwargs)
        self.seconds += time.perf_counter() - start
        self.calls += 1
        if self.progress is not None:
            report(self.progress, steps=tensordict.numel())  # one step of each env in the batch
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
    nested phases included), set when it closes, for the per-batch ``time/*_s`` logs; ``block.name`` is where its
    time is counted (``"policy_update"``, or ``"policy_update/imagination"`` for a sub-phase)."""

    seconds: float = 0.0
    name: str = ""


class PhaseTimer:
    """Seconds spent in each named phase, accumulated over ``with timer.timed(phase):`` blocks.

    The phases partition the time: each second is counted once, so the totals (:attr:`seconds`) never add up to
    more than the wall-clock time the blocks span. Blocks may nest:

    - a block of one of the run's :data:`PHASES` is that phase wherever it opens, and its seconds leave the block
      around it: an evaluation inside a timed policy update adds to ``"evaluation"`` only;
    - a block of another name nested in a block is a sub-phase, ``"<outer>/<name>"`` (:attr:`sub_seconds`): a
      finer split of the block around it, whose seconds stay in that block's total and are not counted again (a
      phase's sub-phases, like a sub-phase's own, are parts of it);
    - a block of another name not nested in any is a phase of its own (MB-MF's ``"relabelling"``).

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
        >>> with timer.timed("model_fit") as fit:
        ...     with timer.timed("normalizers") as sub:
        ...         time.sleep(0.01)
        >>> sub.name, timer.sub_seconds["model_fit/normalizers"] == sub.seconds, timer.seconds["model_fit"] >= 0.01
        ('model_fit/normalizers', True, True)
        >>> with timer.timed("Model fit"):
        ...     pass
        Traceback (most recent call last):
        ...
        ValueError: phase names are lowercase words joined by '_' (e.g. model_fit), got 'Model fit'
    """

    def __init__(self, seconds: dict[str, float] | None = None, sub_seconds: dict[str, float] | None = None):
        self.seconds: dict[str, float] = dict(seconds or {})
        self.sub_seconds: dict[str, float] = dict(sub_seconds or {})
        self._open: list[list] = []  # [name, start, seconds of the top-level phases nested in it, is top-level]

    @contextmanager
    def timed(self, phase: str) -> Iterator[TimedBlock]:
        _check_name(phase)
        top = phase in PHASES or not self._open
        name = phase if top else f"{self._open[-1][0]}/{phase}"
        entry, block = [name, time.perf_counter(), 0.0, top], TimedBlock()
        block.name = name
        self._open.append(entry)
        try:
            yield block
        finally:
            self._open.pop()
            spent = block.seconds = time.perf_counter() - entry[1]
            ledger = self.seconds if top else self.sub_seconds
            ledger[name] = ledger.get(name, 0.0) + spent - entry[2]  # its own time, not the phases nested in it
            if top:  # its seconds leave the blocks around it, up to the phase they would have counted in
                for outer in reversed(self._open):
                    outer[2] += spent
                    if outer[3]:
                        break

    def add(self, phase: str, seconds: float) -> None:
        """Add ``seconds`` measured elsewhere to ``phase`` (``"<outer>/<name>"``: a sub-phase). They count as they
        are: seconds a timed block also spans would count twice."""
        for part in phase.split("/") if isinstance(phase, str) else [phase]:
            _check_name(part)
        if not (isinstance(seconds, (int, float)) and math.isfinite(seconds) and seconds >= 0):
            raise ValueError(f"seconds must be a finite number >= 0, got {seconds!r}")
        ledger = self.sub_seconds if "/" in phase else self.seconds
        ledger[phase] = ledger.get(phase, 0.0) + float(seconds)

    def state_dict(self) -> dict[str, float]:
        """The totals of the closed blocks (an open block counts once it closes)."""
        return dict(self.seconds)

    def load_state_dict(self, seconds: dict[str, float], sub_seconds: dict[str, float] | None = None) -> None:
        self.seconds = dict(seconds)
        self.sub_seconds = dict(sub_seconds or {})


def _check_name(phase) -> None:
    if not isinstance(phase, str) or not _PHASE_NAME.fullmatch(phase):
        raise ValueError(f"phase names are lowercase words joined by '_' (e.g. model_fit), got {phase!r}")
