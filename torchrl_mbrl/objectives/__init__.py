"""Loss modules following TorchRL's LossModule contract."""
from __future__ import annotations

from torchrl_mbrl.objectives.dynamics import DynamicsLoss, MultiStepDynamicsLoss
from torchrl_mbrl.objectives.trpo import TRPOLoss, conjugate_gradient

__all__ = ["DynamicsLoss", "MultiStepDynamicsLoss", "TRPOLoss", "conjugate_gradient"]
