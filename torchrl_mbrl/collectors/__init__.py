"""Data sources beside TorchRL's collectors: on-policy rollouts in imagination."""
from __future__ import annotations

from torchrl_mbrl.collectors.imagined import (
    MEMBER_MODES, BufferStartSampler, EnvResetSampler, ImaginedCollector, InitialStateSampler, MemberMode,
    drop_nonfinite_rollouts,
)

__all__ = ["MEMBER_MODES", "BufferStartSampler", "EnvResetSampler", "ImaginedCollector", "InitialStateSampler",
           "MemberMode", "drop_nonfinite_rollouts"]
