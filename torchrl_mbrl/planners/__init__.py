"""Planners: sampling optimisers and the MPC module that turns them into policies."""
from __future__ import annotations

from torchrl_mbrl.planners.mpc import MPCPlanner
from torchrl_mbrl.planners.optimizers import CEMOptimizer, RandomShootingOptimizer, rank_safe, truncated_normal

__all__ = ["CEMOptimizer", "MPCPlanner", "RandomShootingOptimizer", "rank_safe", "truncated_normal"]
