"""GPS's S-step: distil the local controllers into the neural policy (``PolicyOptTf.update``)."""
from __future__ import annotations

import torch
from tensordict import TensorDict

from torchrl_mbrl.modules.guided_policy import GuidedPolicyNetwork
from torchrl_mbrl.objectives.guided_policy import GuidedPolicyLoss

__all__ = ["GuidedPolicyTrainer"]


class GuidedPolicyTrainer:
    """Fits a :class:`GuidedPolicyNetwork` to the controllers' action means by :class:`GuidedPolicyLoss`.

    As the original: the rows' weights are normalised to mean one, capped at twice their median and divided by
    it, and folded into the precisions; the whitening is fixed at the first fit; each fit shuffles the rows once
    and runs ``iterations`` Adam steps over minibatches of ``batch_size`` in that order (cycling, the partial
    minibatch dropped); Adam's state persists across fits and its L2 weight decay covers every parameter
    (TensorFlow's ``weight_decay * l2_loss`` on the loss). The policy's variance becomes the inverse of the
    mean precision's diagonal.

    Args:
        network: the policy.
        lr / batch_size / iterations / weight_decay / betas: GPS's 1e-3, 25, 3000 (the MBBL example; the
            library default is 5000), 0.005 and Adam's ``beta1`` 0.9.
        seed: the shuffles' seed (``None``: the global RNG).
    """

    def __init__(self, network: GuidedPolicyNetwork, *, lr: float = 1e-3, batch_size: int = 25, iterations: int = 3000,
                 weight_decay: float = 0.005, betas: tuple[float, float] = (0.9, 0.999), seed: int | None = None):
        if lr <= 0 or batch_size < 1 or iterations < 0 or weight_decay < 0:
            raise ValueError(f"need lr > 0, batch_size >= 1, iterations >= 0 and weight_decay >= 0, got {lr}, {batch_size}, "
                             f"{iterations}, {weight_decay}")
        self.network, self.batch_size, self.iterations = network, batch_size, iterations
        self.loss = GuidedPolicyLoss(network)
        self.optimizer = torch.optim.Adam(network.parameters(), lr=lr, betas=betas, weight_decay=weight_decay,
                                          foreach=True)  # one kernel per step for all tensors, not one per tensor
        self.generator = torch.Generator()
        if seed is None:
            self.generator.seed()
        else:
            self.generator.manual_seed(seed)

    @staticmethod
    def robust_weights(weights: torch.Tensor) -> torch.Tensor:
        """The original's normalisation: mean one, at most twice the median of the weights above 0.01, then
        divided by that median."""
        weights = weights * (weights.numel() / weights.sum())
        sorted_w = weights[weights > 1e-2].sort().values
        n = sorted_w.numel()  # numpy's median: an even count averages the middle two
        median = sorted_w[n // 2] if n % 2 else 0.5 * (sorted_w[n // 2 - 1] + sorted_w[n // 2])
        return weights.clamp(max=2 * median) / median

    def fit(self, observations: torch.Tensor, target_action: torch.Tensor, target_precision: torch.Tensor,
            weights: torch.Tensor | None = None) -> list[float]:
        """One S-step on rows ``observations (M, D)``, ``target_action (M, A)``, ``target_precision (M, A, A)``
        (``weights (M,)``, default ones); returns the loss of every Adam step."""
        m, a = target_action.shape
        if observations.shape[0] != m or target_precision.shape != (m, a, a):
            raise ValueError(f"rows disagree: observations {tuple(observations.shape)}, target_action {tuple(target_action.shape)},"
                             f" target_precision {tuple(target_precision.shape)}")
        if m < self.batch_size:
            raise ValueError(f"the S-step needs at least batch_size={self.batch_size} rows, got {m}")
        dtype = self.network.scale.dtype
        weights = torch.ones(m, dtype=dtype, device=target_action.device) if weights is None else weights.to(dtype)
        weights = self.robust_weights(weights)
        precision = (weights[:, None, None] * target_precision.to(dtype))
        self.network.set_whitening(observations)
        order = torch.randperm(m, generator=self.generator).to(observations.device)
        usable = (m // self.batch_size) * self.batch_size
        # shuffled once: the minibatches are then contiguous slices, taken in the same order every epoch
        rows = TensorDict(observation=observations.to(dtype), target_action=target_action.to(dtype),
                          target_precision=precision, batch_size=[m])[order[:usable]]
        losses = torch.zeros(self.iterations, dtype=dtype)
        for i in range(self.iterations):
            start = (i * self.batch_size) % usable
            loss = self.loss(rows[start:start + self.batch_size])["loss_policy"]
            self.optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.optimizer.step()
            losses[i] = loss.detach()
        # A = sum of the original precisions / sum of the weights; the variance is 1 / diag(A)
        mean_precision = target_precision.to(dtype).sum(0) / weights.sum()
        self.network.variance.copy_(1.0 / mean_precision.diagonal())
        return losses.tolist()

    def state_dict(self) -> dict:
        return {"optimizer": self.optimizer.state_dict(), "generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        self.optimizer.load_state_dict(state["optimizer"])
        self.generator.set_state(state["generator"])
