"""Planners: sampling optimisers and the MPC module that turns them into policies; iLQG and its LQR blocks."""
from __future__ import annotations

from torchrl_mbrl.planners.ilqr import ILQRPlanner
from torchrl_mbrl.planners.lqr import DampingSchedule, LQRSolution, closed_loop_rollout, line_search, lqr_backward
from torchrl_mbrl.planners.mpc import MPCPlanner
from torchrl_mbrl.planners.optimizers import CEMOptimizer, RandomShootingOptimizer, rank_safe, truncated_normal

__all__ = [
    "CEMOptimizer",
    "DampingSchedule",
    "ILQRPlanner",
    "LQRSolution",
    "MPCPlanner",
    "RandomShootingOptimizer",
    "closed_loop_rollout",
    "line_search",
    "lqr_backward",
    "rank_safe",
    "truncated_normal",
]
