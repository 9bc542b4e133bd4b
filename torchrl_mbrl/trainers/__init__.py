"""Training routines shared by the recipes."""
from __future__ import annotations

from torchrl_mbrl.trainers.dynamics import DynamicsTrainer, FitResult, drop_nonfinite, nonfinite_rows
from torchrl_mbrl.trainers.guided_policy import GuidedPolicyTrainer
from torchrl_mbrl.trainers.imitation import BehaviourCloning, CloningFit, expert_actions
from torchrl_mbrl.trainers.ppo import PPOTrainer

__all__ = [
    "BehaviourCloning",
    "CloningFit",
    "DynamicsTrainer",
    "FitResult",
    "GuidedPolicyTrainer",
    "PPOTrainer",
    "drop_nonfinite",
    "expert_actions",
    "nonfinite_rows",
]
