"""Training routines shared by the recipes."""
from __future__ import annotations

from torchrl_mbrl.trainers.dynamics import DynamicsTrainer, FitResult, drop_nonfinite, nonfinite_rows

__all__ = ["DynamicsTrainer", "FitResult", "drop_nonfinite", "nonfinite_rows"]
