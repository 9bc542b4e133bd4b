"""Learned models: vectorised ensembles and world models."""
from __future__ import annotations

from torchrl_mbrl.modules.actors import deterministic_actor, gaussian_actor, q_network, value_network
from torchrl_mbrl.modules.ensemble import ACTIVATIONS, EnsembleLinear, EnsembleMLP
from torchrl_mbrl.modules.normalizer import Normalizer, RunningMoments
from torchrl_mbrl.modules.world_model import PROPAGATIONS, EnsembleWorldModel, Propagation

__all__ = [
    "ACTIVATIONS",
    "PROPAGATIONS",
    "EnsembleLinear",
    "EnsembleMLP",
    "EnsembleWorldModel",
    "Normalizer",
    "Propagation",
    "RunningMoments",
    "deterministic_actor",
    "gaussian_actor",
    "q_network",
    "value_network",
]
