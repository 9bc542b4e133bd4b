"""Learned models: vectorised ensembles and world models."""
from __future__ import annotations

from torchrl_mbrl.modules.baseline import LinearFeatureBaseline
from torchrl_mbrl.modules.actors import (
    deterministic_actor, gaussian_actor, gaussian_log_prob, gaussian_network, q_network, reset_log_std, value_network,
)
from torchrl_mbrl.modules.exploration import OrnsteinUhlenbeckNoise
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
    "EnsembleWorldModel",
    "LinearFeatureBaseline",
    "Normalizer",
    "OrnsteinUhlenbeckNoise",
    "Propagation",
    "RunningMoments",
    "SwitchPolicy",
    "TaskCyclingPolicy",
    "deterministic_actor",
    "gaussian_actor",
    "gaussian_log_prob",
    "gaussian_network",
    "q_network",
    "reset_log_std",
    "value_network",
]
