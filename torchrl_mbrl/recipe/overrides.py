"""Per-environment defaults (a recipe folder's ``env_overrides.yaml``) that sit between a recipe's config and its
command line."""
from __future__ import annotations

import os
from collections.abc import Iterable, MutableMapping
from pathlib import Path

from torchrl_mbrl.extras import require

yaml = require("yaml", "recipes", what="torchrl_mbrl.recipe")

__all__ = ["apply_env_overrides", "command_line_keys"]


def command_line_keys(overrides: Iterable[str]) -> set[str]:
    """The keys a Hydra command line sets: ``["env=Hopper", "+x=1", "~y"]`` -> ``{"env", "x", "y"}``."""
    return {o.split("=", 1)[0].lstrip("+~") for o in overrides}


def apply_env_overrides(
    cfg: MutableMapping, path: str | os.PathLike, *, section: str | None = None, explicit: Iterable[str] = ()
) -> MutableMapping:
    """Merge the table ``path[section][cfg["env"]]`` (or ``path[cfg["env"]]`` without a section) into ``cfg``,
    except the keys in ``explicit`` (those the command line set: it always wins). A missing file, section or
    env changes nothing.

    Raises:
        KeyError: the table sets a key the config does not have.

    Examples:
        >>> import tempfile
        >>> path = Path(tempfile.mkdtemp()) / "env_overrides.yaml"
        >>> _ = path.write_text("pets_cem:\\n  Hopper: {horizon: 100, frames_per_batch: 500}\\n")
        >>> apply_env_overrides({"env": "Hopper", "horizon": 30, "frames_per_batch": 1000}, path, section="pets_cem",
        ...                     explicit={"frames_per_batch"})
        {'env': 'Hopper', 'horizon': 100, 'frames_per_batch': 1000}
    """
    path = Path(path)
    if not path.exists():
        return cfg
    table = yaml.safe_load(path.read_text()) or {}
    if section is not None:
        table = table.get(section) or {}
    explicit = set(explicit)
    for key, value in (table.get(cfg["env"]) or {}).items():
        if key not in cfg:
            raise KeyError(f"{path}: {section + '.' if section else ''}{cfg['env']}.{key} is not a config key")
        if key not in explicit:
            cfg[key] = value
    return cfg
