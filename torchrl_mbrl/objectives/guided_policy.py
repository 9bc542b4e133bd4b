"""GPS's S-step loss: the policy's mean regressed onto the local controllers' means, weighted by their precisions."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

__all__ = ["GuidedPolicyLoss"]


class GuidedPolicyLoss(LossModule):
    """``loss_policy = sum_b (mu_b - pi(o_b))' P_b (mu_b - pi(o_b)) / (2 B)`` over a batch of ``B`` rows: the
    policy ``pi`` (any module ``observation -> action mean``) pulled to the controllers' means ``mu`` where
    they are certain (precision ``P``, the controllers' inverse covariances, times the rows' weights).

    With identity precisions this is half the summed squared error per row, ``A / 2`` times the mean
    squared error over actions.

    Examples:
        >>> policy = torch.nn.Linear(3, 2)
        >>> loss = GuidedPolicyLoss(policy)
        >>> td = TensorDict(observation=torch.randn(4, 3), target_action=torch.zeros(4, 2),
        ...                 target_precision=torch.eye(2).expand(4, 2, 2), batch_size=[4])
        >>> out = loss(td)
        >>> torch.allclose(out["loss_policy"], torch.nn.functional.mse_loss(policy(td["observation"]), td["target_action"]))
        True
    """

    @dataclass
    class _AcceptedKeys:
        """Entries read: the observation, the controllers' action means and their precisions."""

        observation: NestedKey = "observation"
        target_action: NestedKey = "target_action"
        target_precision: NestedKey = "target_precision"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(self, policy: torch.nn.Module):
        super().__init__()
        self.policy = policy

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        obs = tensordict.get(self.tensor_keys.observation)
        target = tensordict.get(self.tensor_keys.target_action)
        precision = tensordict.get(self.tensor_keys.target_precision)
        if target.shape[-1:] * 2 != precision.shape[-2:] or target.shape[:-1] != precision.shape[:-2]:
            raise ValueError(f"target_action {tuple(target.shape)} needs target_precision {tuple(target.shape[:-1])} + "
                             f"({target.shape[-1]}, {target.shape[-1]}), got {tuple(precision.shape)}")
        diff = (target - self.policy(obs)).to(precision.dtype)
        quadratic = (diff.unsqueeze(-2) @ precision @ diff.unsqueeze(-1)).squeeze(-1).squeeze(-1)
        return TensorDict(loss_policy=quadratic.sum() / (2 * quadratic.numel()))
