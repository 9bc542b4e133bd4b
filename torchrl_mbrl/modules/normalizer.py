"""Feature whitening fitted from data, stored as buffers (saved with the model's state_dict)."""
from __future__ import annotations

import torch
from torch import nn

__all__ = ["Normalizer"]


class Normalizer(nn.Module):
    """``(x - mean) / std`` per feature; identity until :meth:`fit` is called.

    Features whose std is below ``min_std`` (constant in the data) keep std 1, so they are centred but
    not blown up.

    Examples:
        >>> norm = Normalizer(2)
        >>> norm.fit(torch.tensor([[0.0, 5.0], [2.0, 5.0]]))
        >>> norm(torch.tensor([[2.0, 5.0]]))
        tensor([[1., 0.]])
    """

    def __init__(self, size: int, *, min_std: float = 1e-6):
        super().__init__()
        self.min_std = min_std
        self.register_buffer("mean", torch.zeros(size))
        self.register_buffer("std", torch.ones(size))

    @torch.no_grad()
    def fit(self, data: torch.Tensor) -> None:
        """Set mean and std from ``data`` of shape ``(..., size)``."""
        flat = data.reshape(-1, self.mean.shape[0]).to(self.mean)
        if flat.shape[0] == 0:
            raise ValueError("cannot fit a Normalizer on an empty batch")
        self.mean.copy_(flat.mean(0))
        std = flat.std(0, unbiased=False) if flat.shape[0] > 1 else torch.ones_like(self.std)
        self.std.copy_(torch.where(std < self.min_std, torch.ones_like(std), std))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std

    def inverse(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.std + self.mean
