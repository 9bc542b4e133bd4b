"""dm_control tasks as flat-observation TorchRL envs: specs, names, and a task RNG that checkpoints."""
from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from torchrl_mbrl.envs import env_state_dict, load_env_state_dict
from torchrl_mbrl.envs.dm_control import dm_control_env, dm_control_step_limit, parse_dm_control_name


def test_specs_and_action_repeat():
    env = dm_control_env("cartpole-swingup", action_repeat=8, seed=0)
    check_env_specs(env)
    assert env.observation_spec["observation"].shape == (5,) and env.observation_spec["observation"].dtype == torch.float32
    td = env.rollout(1000)
    assert td.shape == (125,) and td["next", "truncated"][-1].item()  # 1000 control steps / 8


def test_unknown_tasks_and_bad_repeats_are_named():
    with pytest.raises(ValueError, match=r"unknown dm_control task 'cartpole-swingupp' \(did you mean dmc:cartpole-swingup, "
                                         r".*\); valid \(as dmc:<domain>-<task>\): .*cartpole-swingup"):
        dm_control_env("cartpole-swingupp")
    with pytest.raises(ValueError, match="action_repeat must be a positive integer, got 0"):
        dm_control_env("cartpole-swingup", action_repeat=0)


def test_names_take_either_prefix_and_the_step_limit_is_the_tasks():
    assert parse_dm_control_name("dmc:cartpole-swingup") == parse_dm_control_name("dmc/cartpole-swingup") == (
        "cartpole", "swingup")
    assert dm_control_step_limit("cartpole", "swingup") == 1000
    assert dm_control_step_limit("lqr", "lqr_2_1") is None  # no time limit


def test_the_task_rng_checkpoints_at_an_episode_start():
    env = dm_control_env("cartpole-swingup", action_repeat=8, seed=0)
    env.rollout(3)  # an episode in progress
    expected = env.reset()["observation"]  # a collector resets at the episode end: this one is about to start
    state = env_state_dict(env)
    later = env.reset()["observation"]  # the next start, drawn after it
    restored = dm_control_env("cartpole-swingup", action_repeat=8, seed=123)
    load_env_state_dict(restored, state)
    assert torch.equal(restored.reset()["observation"], expected)
    assert not torch.equal(later, expected)
