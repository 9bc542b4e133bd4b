"""A recipe's entry points from its ``train`` and its schema: ``configure`` (per-env defaults, validation) and the
Hydra ``main`` (``--help`` from the schema and the YAML; bad settings exit with status 2)."""
from __future__ import annotations

import functools
import sys
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from torchrl_mbrl.extras import require
from torchrl_mbrl.recipe.help import settings_help
from torchrl_mbrl.recipe.overrides import apply_env_overrides, command_line_keys
from torchrl_mbrl.recipe.settings import RunSettings, check_config, exit_on_config_error

__all__ = ["recipe_main"]

ENV_OVERRIDES = "env_overrides.yaml"


def _config_name(argv: list[str], default: str) -> str:
    """The ``--config-name`` (``-cn``) a Hydra command line selects, else ``default``."""
    for i, arg in enumerate(argv):
        for flag in ("--config-name", "-cn"):
            if arg == flag and i + 1 < len(argv):
                return argv[i + 1]
            if arg.startswith(flag + "="):
                return arg.split("=", 1)[1]
    return default


def recipe_main(train: Callable[[Any], Any], schema: type[RunSettings], script: str, *,
                config_name: str = "config") -> tuple[Callable, Callable[[], None]]:
    """``configure`` and ``main`` of the recipe whose file is ``script`` (its ``__file__``).

    The recipe's folder holds its YAML configs and, optionally, ``env_overrides.yaml``. A folder of several
    configs is one recipe with variants (``--config-name``): each config names its variant in ``algorithm``, and
    ``env_overrides.yaml`` has one section per variant.

    Args:
        train: runs a validated config (an instance of ``schema``).
        schema: the recipe's settings class.
        script: the recipe's file; its folder holds the configs, its name names the recipe.
        config_name: the config ``main`` composes unless ``--config-name`` says otherwise.

    Returns:
        ``configure(cfg, command_line=())``: the config with ``env_overrides.yaml``'s entry for ``cfg.env``
        merged in, except the keys the command line set, validated (a ``schema`` instance, or
        :class:`~torchrl_mbrl.recipe.ConfigError` naming every bad key); and ``main()``, the Hydra entry point
        (``--help``/``-h``: the settings, their rules, defaults and comments; ``--hydra-help``: Hydra's).
    """
    folder, name = Path(script).resolve().parent, Path(script).stem
    overrides = folder / ENV_OVERRIDES
    variants = sorted(p.stem for p in folder.glob("*.yaml") if p.name != ENV_OVERRIDES)

    def configure(cfg, command_line: Iterable[str] = ()) -> RunSettings:
        variant = cfg["algorithm"] if len(variants) > 1 else None
        cfg = apply_env_overrides(cfg, overrides, section=variant, explicit=command_line_keys(command_line))
        return check_config(cfg, schema, name=variant or name)

    configure.__doc__ = f"The {name} config validated as :class:`{schema.__name__}`; see :func:`recipe_main`."

    @functools.wraps(train)  # Hydra names the job (and its log) after the recipe's module, as it unwraps this
    def run(cfg) -> None:
        from hydra.core.hydra_config import HydraConfig

        with exit_on_config_error():  # bad settings: one line per key, exit status 2
            train(configure(cfg, HydraConfig.get().overrides.task))

    def main() -> None:
        """The command line: Hydra composes the config from ``sys.argv``; ``--help`` prints the settings."""
        argv = sys.argv[1:]
        if "--help" in argv or "-h" in argv:  # before Hydra, whose own help (--hydra-help) has no settings
            module = sys.modules.get(train.__module__)
            about = ((module.__doc__ or "") if module else "").strip().split("\n\n")[0]
            chosen = _config_name(argv, config_name)
            if chosen not in variants:
                print(f"error: --config-name {chosen}: not a config of {folder.name}; valid: {', '.join(variants)}",
                      file=sys.stderr)
                raise SystemExit(2)
            variant_flag = " [--config-name VARIANT]" if len(variants) > 1 else ""
            usage = f"python recipes/{folder.name}/{Path(script).name}{variant_flag} [key=value ...]"
            print(settings_help(schema, folder / f"{chosen}.yaml", usage=usage, about=about, variants=variants,
                                default_variant=config_name, env_overrides=overrides))
            return
        hydra = require("hydra", "recipes", what="a recipe's command line")  # only here: configure does without it

        hydra.main(config_path=str(folder), config_name=config_name, version_base=None)(run)()

    return configure, main
