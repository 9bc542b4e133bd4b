"""Run bookkeeping shared by every recipe: results files, logging, progress, checkpoints, per-env config defaults, typed settings."""
from __future__ import annotations

from torchrl_mbrl.record.config import apply_env_overrides, command_line_keys
from torchrl_mbrl.record.files import DamagedCheckpointError, RunDirBusyError, RunSetupError
from torchrl_mbrl.record.results import RESULTS_FORMAT, RunResults, final_performance, library_versions
from torchrl_mbrl.record.run import LOGGERS, METRIC_STREAMS, ResumeSettingsError, Run, RunExistsError, RunInterrupted
from torchrl_mbrl.record.schema import (
    ClipPPOSettings, ConfigError, DynaSettings, EnsembleDynaSettings, OffPolicySettings, OnPolicySettings, ReplaySettings,
    RunSettings, check_config, exit_on_config_error, host_checks, host_checks_enabled, setting,
)
from torchrl_mbrl.record.timing import ActionTimer

__all__ = [
    "ActionTimer",
    "ClipPPOSettings",
    "ConfigError",
    "DamagedCheckpointError",
    "DynaSettings",
    "EnsembleDynaSettings",
    "LOGGERS",
    "METRIC_STREAMS",
    "OffPolicySettings",
    "OnPolicySettings",
    "RESULTS_FORMAT",
    "ReplaySettings",
    "ResumeSettingsError",
    "Run",
    "RunDirBusyError",
    "RunExistsError",
    "RunInterrupted",
    "RunResults",
    "RunSettings",
    "RunSetupError",
    "apply_env_overrides",
    "check_config",
    "command_line_keys",
    "exit_on_config_error",
    "final_performance",
    "host_checks",
    "host_checks_enabled",
    "library_versions",
    "setting",
]
