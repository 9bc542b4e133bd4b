"""Environments for model-based RL, generic over the task: definitions and their TorchRL / Gymnasium envs,
reward and termination modules, noise transforms, batched true dynamics and imagined rollouts.

Nothing here knows the MBBL suite; the suite (``torchrl_mbrl.suite``) is built on these blocks.
"""
from __future__ import annotations

from torchrl_mbrl.compat import former_names
from torchrl_mbrl.envs.definition import EnvDefinition, Simulator
from torchrl_mbrl.envs.definition_env import DefinitionEnv
from torchrl_mbrl.envs.derivatives import LINEARIZATIONS, Linearization, RewardExpansion, linearize, quadratize_reward
from torchrl_mbrl.envs.episode import GRACE_RULES, Episode
from torchrl_mbrl.envs.functional import RewardFunction, TerminationFunction
from torchrl_mbrl.envs.ground_truth import GT_PROTOCOLS, GroundTruthDynamics, GroundTruthProtocol
from torchrl_mbrl.envs.gymnasium_env import DefinitionGymnasiumEnv
from torchrl_mbrl.envs.imagined import (
    REWARD_OBSERVATIONS, TERMINATION_HANDLING, DynamicsModel, ModelEnv, TerminationHandling, tensor_callable,
)
from torchrl_mbrl.envs.tasks import (
    TASK_FORMS, ActionClip, Task, action_bounds, clip_actions, flat_float_env, get_task, register_env,
    registered_envs, rescales_actions, task_problem, unregister_env, with_transforms,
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
    "TASK_FORMS",
    "TERMINATION_HANDLING",
    "ActionClip",
    "ActionNoise",
    "DefinitionEnv",
    "DynamicsModel",
    "DefinitionGymnasiumEnv",
    "EnvDefinition",
    "Episode",
    "GroundTruthDynamics",
    "GroundTruthProtocol",
    "ModelEnv",
    "Linearization",
    "ObservationNoise",
    "RewardExpansion",
    "RewardFunction",
    "Simulator",
    "Task",
    "TerminationFunction",
    "TerminationHandling",
    "action_bounds",
    "add_noise",
    "clip_actions",
    "env_state_dict",
    "episode_tensordict",
    "flat_float_env",
    "get_task",
    "linearize",
    "load_env_state_dict",
    "tensor_callable",
    "quadratize_reward",
    "register_env",
    "rescales_actions",
    "registered_envs",
    "task_problem",
    "unregister_env",
    "with_transforms",
]


# the former name of ModelEnv, for one release (torchrl.envs.model_based.ImaginedEnv is PILCO's mean/var env)
__getattr__ = former_names(__name__, ImaginedEnv=("torchrl_mbrl.envs.ModelEnv", ModelEnv))
