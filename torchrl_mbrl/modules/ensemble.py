"""Vectorised ensembles of MLPs: K members, one batched matmul per layer, no Python loop over members."""
from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn

from torchrl_mbrl.modules import activations
from torchrl_mbrl.modules.activations import ACTIVATIONS

__all__ = ["ACTIVATIONS", "EnsembleLinear", "EnsembleMLP"]


class EnsembleLinear(nn.Module):
    """``K`` independent affine maps applied as one ``baddbmm``: ``(K, N, in) -> (K, N, out)``.

    Every member is drawn independently from a truncated normal with std ``1 / (2 sqrt(in))`` (the PETS
    initialisation), so members start different.

    Args:
        num_members: K.
        in_features / out_features: the layer sizes.
    """

    def __init__(self, num_members: int, in_features: int, out_features: int):
        super().__init__()
        self.num_members, self.in_features, self.out_features = num_members, in_features, out_features
        self.weight = nn.Parameter(torch.empty(num_members, in_features, out_features))
        self.bias = nn.Parameter(torch.zeros(num_members, 1, out_features))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        std = 1.0 / (2.0 * math.sqrt(self.in_features))
        nn.init.trunc_normal_(self.weight, std=std, a=-2 * std, b=2 * std)
        nn.init.zeros_(self.bias)

    def forward(self, x: torch.Tensor, members: torch.Tensor | slice | None = None) -> torch.Tensor:
        weight, bias = self.weight, self.bias
        if isinstance(members, slice):  # a range of members: views of the weights, no copy
            weight, bias = weight[members], bias[members]
        elif members is not None:
            weight, bias = weight.index_select(0, members), bias.index_select(0, members)
        if x.shape[0] != weight.shape[0]:  # one input shared by every member
            x = x.expand(weight.shape[0], *x.shape[1:])
        return torch.baddbmm(bias, x, weight)

    def extra_repr(self) -> str:
        return f"num_members={self.num_members}, in_features={self.in_features}, out_features={self.out_features}"


class EnsembleMLP(nn.Module):
    """An ensemble of MLPs with a deterministic or Gaussian head.

    With ``probabilistic=True`` the head outputs a mean and a log-variance per output dimension; the
    log-variance is kept within learnable soft bounds ``[min_logvar, max_logvar]`` (per member, as PETS,
    Chua et al. 2018, https://arxiv.org/abs/1805.12114), whose tightness the Gaussian NLL loss rewards.

    Args:
        num_members: K (1 for a single network).
        in_features / out_features: input and output sizes.
        hidden_sizes: widths of the hidden layers, e.g. ``(200, 200, 200, 200)``.
        activation: one of :data:`ACTIVATIONS`.
        probabilistic: Gaussian head (mean, log-variance) instead of a point prediction.
        weight_decay: L2 coefficient per layer (``len(hidden_sizes) + 1`` values, or one for all), as
            ``weight_decay_loss`` computes it.
        min_logvar / max_logvar: initial soft bounds of the log-variance.

    Examples:
        >>> net = EnsembleMLP(5, 23, 17, hidden_sizes=(200,) * 4, activation="swish", probabilistic=True)
        >>> mean, logvar = net(torch.randn(5, 32, 23))
        >>> mean.shape, logvar.shape
        (torch.Size([5, 32, 17]), torch.Size([5, 32, 17]))
    """

    def __init__(
        self,
        num_members: int,
        in_features: int,
        out_features: int,
        *,
        hidden_sizes: Sequence[int] = (200, 200, 200, 200),
        activation: str = "swish",
        probabilistic: bool = False,
        weight_decay: float | Sequence[float] = 0.0,
        min_logvar: float = -10.0,
        max_logvar: float = 0.5,
    ):
        super().__init__()
        if num_members < 1:
            raise ValueError(f"num_members must be >= 1, got {num_members}")
        act = activations.activation(activation)  # a bad name fails before any layer is built
        sizes = [in_features, *hidden_sizes]
        n_layers = len(sizes)
        decay = [float(weight_decay)] * n_layers if isinstance(weight_decay, (int, float)) else list(weight_decay)
        if len(decay) != n_layers or any(d < 0 for d in decay):
            raise ValueError(
                f"weight_decay must be one value >= 0 or {n_layers} of them (hidden layers + output), got {weight_decay!r}"
            )
        self.num_members, self.in_features, self.out_features = num_members, in_features, out_features
        self.probabilistic = probabilistic
        self.weight_decay = decay
        head = out_features * (2 if probabilistic else 1)
        self.layers = nn.ModuleList(
            EnsembleLinear(num_members, i, o) for i, o in zip(sizes, [*sizes[1:], head])
        )
        self.activation = activation
        # in-place at inference (no grad) skips an allocation per layer, several times cheaper than the
        # out-of-place op on CPU for planner-sized batches
        self.act, self.act_inplace = act, activations.activation(activation, inplace=True)
        if probabilistic:
            self.min_logvar = nn.Parameter(torch.full((num_members, 1, out_features), float(min_logvar)))
            self.max_logvar = nn.Parameter(torch.full((num_members, 1, out_features), float(max_logvar)))

    def forward(
        self, x: torch.Tensor, members: torch.Tensor | slice | None = None, *, with_logvar: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor | None]:
        """``(K or 1, N, in) -> mean (K, N, out), logvar (K, N, out) or None``.

        ``members`` (long, ``(E,)``, or a ``slice`` of members, which runs on views of their weights) runs
        only those members; the leading dim is then E.
        ``with_logvar=False`` skips the log-variance (returned as None) when only means are needed.
        """
        activation = self.act if torch.is_grad_enabled() else self.act_inplace
        last = len(self.layers) - 1
        for i, layer in enumerate(self.layers):
            # EnsembleLinear's math without the module call (so no hooks on the layers): the call costs more
            # than the layer's own matmul at the small batches of on-policy imagination (imagined_onpolicy.py)
            x = EnsembleLinear.forward(layer, x, members)
            if i < last:
                x = activation(x)
        out = x
        if not self.probabilistic:
            return out, None
        if not with_logvar:
            return out[..., : self.out_features], None
        mean, raw_logvar = out.split(self.out_features, dim=-1)
        max_lv, min_lv = self.max_logvar, self.min_logvar
        if isinstance(members, slice):
            max_lv, min_lv = max_lv[members], min_lv[members]
        elif members is not None:
            max_lv, min_lv = max_lv.index_select(0, members), min_lv.index_select(0, members)
        logvar = max_lv - nn.functional.softplus(max_lv - raw_logvar.to(max_lv.dtype))
        logvar = min_lv + nn.functional.softplus(logvar - min_lv)
        return mean, logvar

    def weight_decay_loss(self) -> torch.Tensor:
        """``sum_l decay_l * ||W_l||^2 / 2`` summed over members (PETS's per-layer L2 term)."""
        total = self.layers[0].weight.new_zeros(())
        for decay, layer in zip(self.weight_decay, self.layers):
            if decay > 0:
                total = total + decay * 0.5 * layer.weight.pow(2).sum()
        return total

    def logvar_bound_loss(self) -> torch.Tensor:
        """``sum(max_logvar) - sum(min_logvar)``: small when the bounds are tight (0 if deterministic)."""
        if not self.probabilistic:
            return self.layers[0].weight.new_zeros(())
        return self.max_logvar.sum() - self.min_logvar.sum()
