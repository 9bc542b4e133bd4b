"""Guards against non-finite numbers: a learner that goes NaN fails loudly, naming the phase and the tensors,
instead of training on, saving the NaN weights, or reporting a frozen run as finished."""
from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import torch

__all__ = ["NonFiniteError", "check_finite", "nonfinite_tensors"]


class NonFiniteError(RuntimeError):
    """A module, optimiser or tensor holds a NaN or an inf where none may be: the message names the phase,
    the object and its first bad entries."""


def _floating_leaves(tree: Any, prefix: str = ""):
    if torch.is_tensor(tree):
        if tree.is_floating_point() or tree.is_complex():
            yield prefix, tree
    elif isinstance(tree, Mapping):
        for key, value in tree.items():
            yield from _floating_leaves(value, f"{prefix}.{key}" if prefix else str(key))
    elif isinstance(tree, (list, tuple)):
        for i, value in enumerate(tree):
            yield from _floating_leaves(value, f"{prefix}[{i}]")


def nonfinite_tensors(obj: Any) -> list[str]:
    """The names of the floating tensors of ``obj`` that hold a NaN or an inf: ``obj`` is a tensor, an
    ``nn.Module`` (its parameters and buffers), a ``torch.optim.Optimizer`` (its state), anything with a
    ``state_dict()``, or a nest of dicts and lists of tensors.

    Examples:
        >>> net = torch.nn.Linear(2, 1)
        >>> nonfinite_tensors(net)
        []
        >>> with torch.no_grad():
        ...     net.bias.fill_(float("nan"))
        Parameter containing:
        tensor([nan], requires_grad=True)
        >>> nonfinite_tensors(net)
        ['bias']
    """
    if isinstance(obj, torch.nn.Module):
        tree = dict(obj.named_parameters())
        tree.update(dict(obj.named_buffers()))
    elif hasattr(obj, "state_dict") and not torch.is_tensor(obj):
        tree = obj.state_dict()
    else:
        tree = obj
    return [name or "tensor" for name, value in _floating_leaves(tree) if not bool(torch.isfinite(value).all())]


def check_finite(phase: str, **objects: Any) -> None:
    """Raise :class:`NonFiniteError` if any of ``objects`` (by name, see :func:`nonfinite_tensors`) holds a NaN
    or an inf; ``phase`` says where the run was (``"SLBO value fit"``, ``"checkpoint"``).

    Examples:
        >>> check_finite("update", weights=torch.ones(3))
        >>> check_finite("update", weights=torch.tensor([1.0, float("inf")]))
        Traceback (most recent call last):
        ...
        torchrl_mbrl.finite.NonFiniteError: update: weights went non-finite (tensor)
    """
    bad = {name: found for name, obj in objects.items() if (found := nonfinite_tensors(obj))}
    if bad:
        what = "; ".join(f"{name} went non-finite ({', '.join(found[:4])}{', ...' if len(found) > 4 else ''})"
                         for name, found in bad.items())
        raise NonFiniteError(f"{phase}: {what}")
