"""The activations a network can be built with, by name: one table for the ensembles and the actors."""
from __future__ import annotations

import torch
from torch import nn

__all__ = ["ACTIVATIONS", "activation", "activation_class"]


class Tanh(nn.Tanh):
    """``nn.Tanh`` with the ``inplace`` option of the other activations, which the ensembles use at inference."""

    def __init__(self, inplace: bool = False):
        super().__init__()
        self.inplace = inplace

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x.tanh_() if self.inplace else torch.tanh(x)

    def extra_repr(self) -> str:
        return "inplace=True" if self.inplace else ""


# every class takes ``inplace`` (nn.Identity ignores it)
ACTIVATIONS: dict[str, type[nn.Module]] = {
    "relu": nn.ReLU,
    "swish": nn.SiLU,  # PETS's swish: x * sigmoid(x)
    "silu": nn.SiLU,
    "tanh": Tanh,
    "elu": nn.ELU,
    "identity": nn.Identity,
}


def activation_class(name: str) -> type[nn.Module]:
    """The class of activation ``name`` (for builders such as TorchRL's ``MLP`` that make their own)."""
    if name not in ACTIVATIONS:
        raise ValueError(f"unknown activation {name!r}; valid: {', '.join(ACTIVATIONS)}")
    return ACTIVATIONS[name]


def activation(name: str, *, inplace: bool = False) -> nn.Module:
    """A new activation module ``name``, one of :data:`ACTIVATIONS`.

    Examples:
        >>> activation("swish")
        SiLU()
        >>> activation("gelu")
        Traceback (most recent call last):
        ...
        ValueError: unknown activation 'gelu'; valid: relu, swish, silu, tanh, elu, identity
    """
    return activation_class(name)(inplace=inplace)
