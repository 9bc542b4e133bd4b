"""Run bookkeeping shared by every recipe: results files, logging, progress, checkpoints."""
from __future__ import annotations

from torchrl_mbrl.record.results import RESULTS_FORMAT, RunResults, library_versions
from torchrl_mbrl.record.run import LOGGERS, Run
from torchrl_mbrl.record.timing import ActionTimer

__all__ = ["ActionTimer", "LOGGERS", "RESULTS_FORMAT", "Run", "RunResults", "library_versions"]
