"""Environments for model-based RL, generic over the task: definitions and their TorchRL / Gymnasium envs,
reward and termination modules, noise transforms, batched true dynamics and imagined rollouts.

Nothing here knows the MBBL suite; the suite (``torchrl_mbrl.suite``) is built on these blocks.
"""
from __future__ import annotations

from torchrl_mbrl.envs.definition import EnvDefinition, Simulator
from torchrl_mbrl.envs.definition_env import DefinitionEnv
from torchrl_mbrl.envs.derivatives import LINEARIZATIONS, Linearization, RewardExpansion, linearize, quadratize_reward
from torchrl_mbrl.envs.episode import GRACE_RULES, Episode
from torchrl_mbrl.envs.functional import RewardFunction, TerminationFunction
from torchrl_mbrl.envs.ground_truth import GT_PROTOCOLS, GroundTruthDynamics, GroundTruthProtocol
from torchrl_mbrl.envs.gymnasium_env import DefinitionGymnasiumEnv
from torchrl_mbrl.envs.imagined import (
    REWARD_OBSERVATIONS, TERMINATION_HANDLING, DynamicsModel, ImaginedEnv, TerminationHandling, tensor_callable,
)
from torchrl_mbrl.envs.transforms import (
    NOISE_DISTRIBUTIONS,
    ActionNoise,
    ObservationNoise,
    add_noise,
    env_state_dict,
    episode_tensordict,
    load_env_state_dict,
)

__all__ = [
    "GT_PROTOCOLS",
    "GRACE_RULES",
    "LINEARIZATIONS",
    "NOISE_DISTRIBUTIONS",
    "REWARD_OBSERVATIONS",
    "TERMINATION_HANDLING",
    "ActionNoise",
    "DefinitionEnv",
    "DynamicsModel",
    "DefinitionGymnasiumEnv",
    "EnvDefinition",
    "Episode",
    "GroundTruthDynamics",
    "GroundTruthProtocol",
    "ImaginedEnv",
    "Linearization",
    "ObservationNoise",
    "RewardExpansion",
    "RewardFunction",
    "Simulator",
    "TerminationFunction",
    "TerminationHandling",
    "add_noise",
    "env_state_dict",
    "episode_tensordict",
    "linearize",
    "load_env_state_dict",
    "tensor_callable",
    "quadratize_reward",
]
