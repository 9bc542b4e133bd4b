"""Learned models and policies: vectorised ensembles and world models, actors, GPS's local linear-Gaussian models."""
from __future__ import annotations

from torchrl_mbrl.modules.baseline import LinearFeatureBaseline
from torchrl_mbrl.modules.actors import (
    deterministic_actor, gaussian_actor, gaussian_log_prob, gaussian_network, moment_controller_actor, q_network, reset_log_std,
    value_network,
)
from torchrl_mbrl.modules.exploration import OrnsteinUhlenbeckNoise
from torchrl_mbrl.modules.gmm import GaussianMixture, NIWPrior
from torchrl_mbrl.modules.gp import SparseGP, SparseGPWorldModel, kmeans, minimize_keep_best
from torchrl_mbrl.modules.guided_policy import GuidedPolicyActor, GuidedPolicyNetwork
from torchrl_mbrl.modules.linear_gaussian import (
    DynamicsPrior, LinearGaussianController, LinearGaussianDynamics, LinearGaussianPolicy, PolicyPrior, SmoothedNoise,
    fit_conditional_gaussian, init_lqr_controller, smooth_noise,
)
from torchrl_mbrl.modules.ensemble import ACTIVATIONS, EnsembleLinear, EnsembleMLP
from torchrl_mbrl.modules.normalizer import Normalizer, RunningMoments
from torchrl_mbrl.modules.switch_policy import SwitchPolicy
from torchrl_mbrl.modules.task_policy import TaskCyclingPolicy
from torchrl_mbrl.modules.world_model import PROPAGATIONS, EnsembleWorldModel, Propagation

__all__ = [
    "ACTIVATIONS",
    "PROPAGATIONS",
    "EnsembleLinear",
    "EnsembleMLP",
    "DynamicsPrior",
    "EnsembleWorldModel",
    "GaussianMixture",
    "GuidedPolicyActor",
    "GuidedPolicyNetwork",
    "LinearFeatureBaseline",
    "LinearGaussianController",
    "LinearGaussianDynamics",
    "LinearGaussianPolicy",
    "NIWPrior",
    "Normalizer",
    "OrnsteinUhlenbeckNoise",
    "PolicyPrior",
    "Propagation",
    "RunningMoments",
    "SmoothedNoise",
    "SparseGP",
    "SparseGPWorldModel",
    "SwitchPolicy",
    "TaskCyclingPolicy",
    "deterministic_actor",
    "fit_conditional_gaussian",
    "gaussian_actor",
    "gaussian_log_prob",
    "gaussian_network",
    "init_lqr_controller",
    "kmeans",
    "minimize_keep_best",
    "moment_controller_actor",
    "q_network",
    "reset_log_std",
    "smooth_noise",
    "value_network",
]
