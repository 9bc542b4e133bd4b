"""Run bookkeeping shared by every recipe: results files, logging, progress, checkpoints, per-env config defaults."""
from __future__ import annotations

from torchrl_mbrl.record.config import apply_env_overrides, command_line_keys
from torchrl_mbrl.record.results import RESULTS_FORMAT, RunResults, final_performance, library_versions
from torchrl_mbrl.record.run import LOGGERS, Run
from torchrl_mbrl.record.timing import ActionTimer

__all__ = [
    "ActionTimer",
    "LOGGERS",
    "RESULTS_FORMAT",
    "Run",
    "RunResults",
    "apply_env_overrides",
    "command_line_keys",
    "final_performance",
    "library_versions",
]
