"""Envs the benchmark sweeps register (``TORCHRL_MBRL_ENVS=registered_envs``, with ``benchmarks/`` on the path):
Gymnasium envs with what Gymnasium does not give a model, here their termination rule.

    TORCHRL_MBRL_ENVS=registered_envs PYTHONPATH=benchmarks python -m torchrl_mbrl.bench run config=...
"""
from __future__ import annotations

import torch
from torchrl.envs import GymEnv

from torchrl_mbrl.envs import register_env, registered_envs


def inverted_pendulum_falls(next_observation: torch.Tensor) -> torch.Tensor:
    """Gymnasium's InvertedPendulum-v5 ends an episode when the pole leaves |angle| <= 0.2 (observation 1) or a
    value is not finite: the same rule on imagined observations, ``(..., 1)`` bool."""
    fallen = next_observation[..., 1:2].abs() > 0.2
    return fallen | ~torch.isfinite(next_observation).all(-1, keepdim=True)


if "InvertedPendulum-v5-with-termination" not in registered_envs():
    # the reward is still learned (none given): the ensemble's head learns Gymnasium's 1 per step alive
    register_env("InvertedPendulum-v5-with-termination", lambda: GymEnv("InvertedPendulum-v5"),
                 termination=inverted_pendulum_falls, horizon=1000)
