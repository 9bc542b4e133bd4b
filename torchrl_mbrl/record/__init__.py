"""Run bookkeeping shared by every recipe: results files, logging, progress, checkpoints (the settings: :mod:`torchrl_mbrl.recipe`)."""
from __future__ import annotations

from torchrl_mbrl.compat import former_names
from torchrl_mbrl.record.batches import BatchSchedule
from torchrl_mbrl.record.checkpoint import RunCheckpoint
from torchrl_mbrl.record.files import DamagedCheckpointError, RunDirBusyError, RunSetupError
from torchrl_mbrl.record.results import RESULTS_FORMAT, RunResults, final_performance, library_versions
from torchrl_mbrl.record.run import LOGGERS, METRIC_STREAMS, ResumeSettingsError, Run, RunExistsError, RunInterrupted
from torchrl_mbrl.record.timing import ActionTimer

__all__ = [
    "ActionTimer",
    "BatchSchedule",
    "DamagedCheckpointError",
    "LOGGERS",
    "METRIC_STREAMS",
    "RESULTS_FORMAT",
    "ResumeSettingsError",
    "Run",
    "RunCheckpoint",
    "RunDirBusyError",
    "RunExistsError",
    "RunInterrupted",
    "RunResults",
    "RunSetupError",
    "final_performance",
    "library_versions",
]


# the former name, for one release: torchrl.checkpoint.Checkpoint is another contract
__getattr__ = former_names(__name__, Checkpoint=("torchrl_mbrl.record.RunCheckpoint", RunCheckpoint))
