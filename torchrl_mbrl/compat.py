"""The differences between the supported torchrl / tensordict releases (0.14 and 0.15), handled in one place, and
this project's former names (:func:`former_names`).

The rest of the code imports what differs from here instead of testing versions itself. Importing
:mod:`torchrl_mbrl` applies the patches below once.

Examples:
    >>> from torchrl_mbrl.compat import TENSORDICT_VERSION, TORCHRL_VERSION
    >>> (0, 14) <= TORCHRL_VERSION[:2] < (0, 16) and (0, 14) <= TENSORDICT_VERSION[:2] < (0, 16)
    True
"""
from __future__ import annotations

import re
import warnings
from collections.abc import Callable
from typing import Any

import tensordict
import torch
import torchrl
from tensordict import TensorDictBase

__all__ = ["TENSORDICT_VERSION", "TORCHRL_VERSION", "former_names", "release"]


def release(version: str) -> tuple[int, ...]:
    """The release numbers of a version string: ``"0.15.0"`` -> ``(0, 15, 0)``, ``"2.13.0+cpu"`` -> ``(2, 13, 0)``.

    Examples:
        >>> release("0.14.3"), release("0.15.0rc1"), release("2.13.0+cpu")
        ((0, 14, 3), (0, 15, 0), (2, 13, 0))
    """
    return tuple(int(part) for part in re.match(r"(\d+)\.(\d+)(?:\.(\d+))?", version).groups(default="0"))


TORCHRL_VERSION = release(torchrl.__version__)
TENSORDICT_VERSION = release(tensordict.__version__)


def _write_plain_tensors_directly() -> None:
    """tensordict 0.14 sends every output of a ``TensorDictModule`` through ``TensorDict.from_any``, which calls
    ``importlib.util.find_spec("pandas")`` each time before returning a plain tensor unchanged: ~50 us per write
    where pandas is absent (the core install), and an import of pandas (~0.5 s) at the first write where it is
    installed. tensordict 0.15 writes plain tensors straight; this gives 0.14 the same shortcut, with the same
    result."""
    if TENSORDICT_VERSION[:2] >= (0, 15) or getattr(TensorDictBase.from_any, "_plain_tensor_shortcut", False):
        return
    convert = TensorDictBase.from_any.__func__

    def from_any(cls, obj, **kwargs):
        if type(obj) is torch.Tensor:
            return obj  # what 0.14's from_any returns for a plain tensor, after its pandas and h5py probes
        return convert(cls, obj, **kwargs)

    from_any.__doc__, from_any.__wrapped__ = convert.__doc__, convert
    from_any._plain_tensor_shortcut = True
    TensorDictBase.from_any = classmethod(from_any)


_write_plain_tensors_directly()


def former_names(module: str, **renamed: tuple[str, Any]) -> Callable[[str], Any]:
    """A module ``__getattr__`` serving names the project renamed (where TorchRL uses the name for another
    contract), for one release: each former name returns the same object, with a DeprecationWarning naming the new
    one. ``__getattr__ = former_names(__name__, ImaginedEnv=("torchrl_mbrl.envs.ModelEnv", ModelEnv))``.

    Examples:
        >>> import pytest
        >>> getattr_ = former_names("pkg", Old=("pkg.New", int))
        >>> with pytest.warns(DeprecationWarning, match="pkg.Old is deprecated: use pkg.New"):
        ...     getattr_("Old")
        <class 'int'>
    """

    def __getattr__(name: str) -> Any:
        if name not in renamed:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        new_name, value = renamed[name]
        warnings.warn(f"{module}.{name} is deprecated: use {new_name} (the same object)", DeprecationWarning,
                      stacklevel=2)
        return value

    return __getattr__
