"""Loss modules following TorchRL's LossModule contract, and the natural-gradient step they share."""
from __future__ import annotations

from torchrl_mbrl.objectives.dynamics import DynamicsLoss, MultiStepDynamicsLoss
from torchrl_mbrl.objectives.guided_policy import GuidedPolicyLoss
from torchrl_mbrl.objectives.maml import MAMLTRPOLoss
from torchrl_mbrl.objectives.natural_gradient import conjugate_gradient, fisher_vector_product, natural_gradient_step
from torchrl_mbrl.objectives.pilco import PILCOLoss, psd_cholesky, sigma_point_expectation
from torchrl_mbrl.objectives.svg import SVG1Loss, gaussian_kl
from torchrl_mbrl.objectives.trpo import TRPOLoss

__all__ = ["DynamicsLoss", "GuidedPolicyLoss", "MAMLTRPOLoss", "MultiStepDynamicsLoss", "PILCOLoss", "SVG1Loss", "TRPOLoss", "conjugate_gradient",
           "fisher_vector_product", "gaussian_kl", "natural_gradient_step", "psd_cholesky", "sigma_point_expectation"]
