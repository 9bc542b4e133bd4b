"""The optional parts of the install: a module an extra provides is imported through :func:`require`, which names
the extra to install when the module is missing.

The core install (``pip install torchrl_mbrl``) holds the library: torch, torchrl, tensordict, gymnasium, mujoco and
numpy. The extras hold the rest:

==========  ============================================================  ==========================================
extra       provides                                                      used by
==========  ============================================================  ==========================================
recipes     hydra-core, omegaconf, pyyaml, tqdm                           :mod:`torchrl_mbrl.recipe` and ``recipes/``
bench       the recipes' packages and matplotlib                          :mod:`torchrl_mbrl.bench` and its figures
dmc         dm-control                                                    ``dmc:<domain>-<task>`` envs
wandb       wandb                                                         ``logger=wandb``
ray         ray                                                           ``launcher=ray``
slurm       submitit                                                      ``launcher=slurm``
all         every extra above
test        pytest, pytest-xdist and ``all``
==========  ============================================================  ==========================================
"""
from __future__ import annotations

import importlib
import sys
import types

__all__ = ["EXTRAS", "MissingExtraError", "require"]

#: Each extra and the top-level modules the code imports from it (``tests/test_packaging.py`` checks them against
#: ``pyproject.toml``).
EXTRAS: dict[str, tuple[str, ...]] = {
    "recipes": ("hydra", "omegaconf", "yaml", "tqdm"),
    "bench": ("hydra", "omegaconf", "yaml", "tqdm", "matplotlib"),
    "dmc": ("dm_control",),
    "wandb": ("wandb",),
    "ray": ("ray",),
    "slurm": ("submitit",),
}


class MissingExtraError(ImportError):
    """A module of an optional extra is not installed; the message names the extra to install."""


def require(module: str, extra: str, *, what: str | None = None) -> types.ModuleType:
    """Import ``module`` (``"yaml"``, ``"dm_control.suite"``), or raise an ImportError naming the extra that provides it.

    Args:
        module: the module to import.
        extra: the extra of ``torchrl_mbrl`` that installs it (a key of :data:`EXTRAS`).
        what: the feature that needs it, for the message (default: the calling module).

    Returns:
        The imported module.

    Raises:
        MissingExtraError: ``module`` (or a package it needs) is not installed:
            ``"<what> needs the '<extra>' extra (No module named '<module>'): pip install 'torchrl_mbrl[<extra>]'"``.
        ValueError: ``extra`` is not an extra of the project.

    Examples:
        >>> require("json", "recipes").dumps([1])
        '[1]'
        >>> require("no_such_module", "recipes", what="the recipe")
        Traceback (most recent call last):
        ...
        torchrl_mbrl.extras.MissingExtraError: the recipe needs the 'recipes' extra (No module named 'no_such_module'): pip install 'torchrl_mbrl[recipes]' (in a checkout: pip install -e '.[recipes]')
    """
    if extra not in EXTRAS:
        raise ValueError(f"unknown extra {extra!r}; valid: {', '.join(EXTRAS)}")
    try:
        return importlib.import_module(module)
    except ModuleNotFoundError as error:
        if what is None:
            what = sys._getframe(1).f_globals.get("__name__", module)
        raise MissingExtraError(
            f"{what} needs the {extra!r} extra ({error}): pip install 'torchrl_mbrl[{extra}]' "
            f"(in a checkout: pip install -e '.[{extra}]')",
            name=error.name,
        ) from None
