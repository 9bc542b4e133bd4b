"""Declared keys of the modules that act or plan: ``in_keys`` lists what a call requires and nothing else; the
entries read only when present are in ``optional_in_keys``."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_mbrl.envs import RewardFunction
from torchrl_mbrl.modules import EnsembleWorldModel, OrnsteinUhlenbeckNoise
from torchrl_mbrl.planners import CEMOptimizer, ILQRPlanner, MPCPlanner
from torchrl_mbrl.suite import env_spec, ground_truth_dynamics, imagined_env, make_env


def _inputs(key, batch: int) -> torch.Tensor:
    return {"observation": torch.randn(batch, 3), "action": torch.rand(batch, 1) * 2 - 1}[key]


MODULES = {
    "MPCPlanner": lambda: MPCPlanner(imagined_env(ground_truth_dynamics("Pendulum"), "Pendulum"),
                                     CEMOptimizer(population=16, num_elites=4, iterations=1), horizon=3, seed=0),
    "ILQRPlanner": lambda: ILQRPlanner(ground_truth_dynamics("Pendulum"), RewardFunction(env_spec("Pendulum")),
                                       make_env("Pendulum").action_spec, horizon=3, iterations=1, num_trajectories=2, seed=0),
    "EnsembleWorldModel": lambda: EnsembleWorldModel(3, 1, num_members=2, hidden_sizes=(8,), propagation="fixed_model"),
    "OrnsteinUhlenbeckNoise": lambda: OrnsteinUhlenbeckNoise(1, reset_on_init=True, seed=0),
}
OPTIONAL = {"MPCPlanner": ["is_init"], "ILQRPlanner": ["is_init"], "EnsembleWorldModel": ["member_index"],
            "OrnsteinUhlenbeckNoise": ["is_init"]}


@pytest.mark.parametrize("name", sorted(MODULES))
def test_a_call_with_only_the_in_keys_works(name):
    module = MODULES[name]()
    assert module.optional_in_keys == OPTIONAL[name] and not set(module.in_keys) & set(module.optional_in_keys)
    td = TensorDict({key: _inputs(key, 4) for key in module.in_keys}, batch_size=[4])
    with set_exploration_type(ExplorationType.RANDOM):
        out = module(td)
    for key in module.out_keys:
        assert out.get(key).shape[0] == 4 and bool(torch.isfinite(out.get(key)).all())


def test_the_noise_restarts_only_the_rows_its_optional_key_marks():
    noise = OrnsteinUhlenbeckNoise(1, reset_on_init=True, sigma=0.0, mu=0.0, seed=0)
    noise.state = torch.ones(2, 1)
    with set_exploration_type(ExplorationType.RANDOM):
        out = noise(TensorDict(action=torch.zeros(2, 1), is_init=torch.tensor([[True], [False]]), batch_size=[2]))
    torch.testing.assert_close(out["action"], torch.tensor([[0.0], [0.85]]))  # theta 0.15: 1 -> 0.85; row 0 restarted
    assert OrnsteinUhlenbeckNoise(1).optional_in_keys == []  # without reset_on_init, is_init is never read
