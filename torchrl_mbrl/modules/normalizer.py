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


class RunningMoments(nn.Module):
    """Whitens its input with the cumulative mean and std of everything :meth:`update` has seen, as MBBL's
    PPO/TRPO whitened their policy and value inputs: running sums over all data (starting from a count and a
    square sum of ``prior``), variance floored at ``min_var``, ``std = sqrt(var + eps)``.

    The stats change only when :meth:`update` is called (once per batch, after the update), so a batch is
    scored with the stats its rollouts used. Put one instance in front of both networks (it has no
    parameters; its sums are buffers, saved with ``state_dict()``).

    Examples:
        >>> moments = RunningMoments(2)
        >>> moments.update(torch.tensor([[1.0, 10.0], [3.0, 10.0]]))
        >>> moments.mean, moments.std
        (tensor([1.9900, 9.9502]), tensor([1.0099, 0.7071]))
        >>> moments(torch.tensor([[1.99, 9.9502]])).abs().max() < 1e-4
        tensor(True)
    """

    def __init__(self, size: int, *, prior: float = 0.01, min_var: float = 1e-2, eps: float = 1e-6):
        super().__init__()
        self.min_var, self.eps = min_var, eps
        self.register_buffer("total", torch.zeros(size, dtype=torch.float64))
        self.register_buffer("square_total", torch.full((size,), prior, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(prior, dtype=torch.float64))
        # float32 copies of mean and std, refreshed by update(); with only the prior, mean 0 and std ~1
        self.register_buffer("loc", self.mean.clone())
        self.register_buffer("scale", self.std.clone())

    @torch.no_grad()
    def update(self, data: torch.Tensor) -> None:
        """Add the rows of ``data`` ``(..., size)``, in place (modules holding these buffers see the change)."""
        flat = data.reshape(-1, self.total.shape[0]).to(self.total)
        self.total += flat.sum(0)
        self.square_total += flat.square().sum(0)
        self.count += flat.shape[0]
        self.loc.copy_(self.mean)
        self.scale.copy_(self.std)

    def update_from(self, batch, key="observation", next_key=("next", "observation"), done_key=("next", "done")) -> None:
        """:meth:`update` with a collector batch's observations: every step's, and the last one of each episode
        that ended in it (MBBL counted those too)."""
        done = batch.get(done_key).reshape(batch.shape)
        self.update(torch.cat([batch.get(key).reshape(-1, self.total.shape[0]), batch.get(next_key)[done]]))

    @property
    def mean(self) -> torch.Tensor:
        return (self.total / self.count).float()

    @property
    def std(self) -> torch.Tensor:
        mean = self.total / self.count
        var = (self.square_total / self.count - mean.square()).clamp_min(self.min_var)
        return (var + self.eps).sqrt().float()

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.loc) / self.scale
