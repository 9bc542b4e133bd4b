"""Timing a policy's action selection, for the paper's real-time test (is acting faster than the env's dt?)."""
from __future__ import annotations

import time

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

__all__ = ["ActionTimer"]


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
