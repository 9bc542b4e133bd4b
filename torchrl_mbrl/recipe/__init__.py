"""The recipe kit: typed settings and their checks (:mod:`~torchrl_mbrl.recipe.settings`), the settings recipe
families share (:mod:`~torchrl_mbrl.recipe.families`), per-env defaults
(:mod:`~torchrl_mbrl.recipe.overrides`) and one entry point per recipe (:func:`recipe_main`)::

    configure, main = recipe_main(train, SACSettings, __file__)
"""
from __future__ import annotations

from torchrl_mbrl.recipe.cli import recipe_main
from torchrl_mbrl.recipe.families import (
    ClipPPOSettings, DynaSettings, EnsembleDynaSettings, OffPolicySettings, OnPolicySettings, ReplaySettings,
)
from torchrl_mbrl.recipe.overrides import apply_env_overrides, command_line_keys
from torchrl_mbrl.recipe.settings import (
    ConfigError, Rule, RunSettings, check_config, describe_devices, describe_rule, exit_on_config_error, host_checks,
    host_checks_enabled, options, rule_of, setting,
)

__all__ = [
    "ClipPPOSettings",
    "ConfigError",
    "DynaSettings",
    "EnsembleDynaSettings",
    "OffPolicySettings",
    "OnPolicySettings",
    "ReplaySettings",
    "Rule",
    "RunSettings",
    "apply_env_overrides",
    "check_config",
    "command_line_keys",
    "describe_devices",
    "describe_rule",
    "exit_on_config_error",
    "host_checks",
    "host_checks_enabled",
    "options",
    "recipe_main",
    "rule_of",
    "setting",
]
