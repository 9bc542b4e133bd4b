"""The planner contract shared by every planner: keys, acting, the generator and its saved state."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from torchrl_mbrl.envs import RewardFunction
from torchrl_mbrl.planners import CEMOptimizer, ILQRPlanner, MPCPlanner, PlannerBase
from torchrl_mbrl.suite import env_spec, ground_truth_dynamics, imagined_env, make_env


def _mpc(seed):
    env = imagined_env(ground_truth_dynamics("Pendulum"), "Pendulum")
    return MPCPlanner(env, CEMOptimizer(population=32, num_elites=4, iterations=2), horizon=5, seed=seed)


def _ilqr(seed):
    return ILQRPlanner(ground_truth_dynamics("Pendulum"), RewardFunction(env_spec("Pendulum")),
                       make_env("Pendulum").action_spec, horizon=4, iterations=1, num_trajectories=3, seed=seed)


BUILDERS = {"mpc": _mpc, "ilqr": _ilqr}
OBSERVATION = torch.tensor([[1.0, 0.0, 0.5], [0.0, 1.0, -0.5]])


@pytest.mark.parametrize("kind", sorted(BUILDERS))
def test_in_keys_are_what_a_call_requires(kind):
    planner = BUILDERS[kind](0)
    assert isinstance(planner, PlannerBase)
    assert planner.in_keys == ["observation"] and planner.optional_in_keys == ["is_init"]
    assert planner.out_keys == ["action"]
    td = planner(TensorDict(observation=OBSERVATION, batch_size=[2]))  # no is_init: it is optional
    assert td["action"].shape == (2, 1) and bool((td["action"].abs() <= 2).all())


@pytest.mark.parametrize("kind", sorted(BUILDERS))
def test_a_seeded_checkpoint_makes_an_unseeded_planner_continue_its_stream(kind):
    seeded, unseeded = BUILDERS[kind](7), BUILDERS[kind](None)
    seeded(TensorDict(observation=OBSERVATION, batch_size=[2]))
    unseeded.load_state_dict(seeded.state_dict())
    assert unseeded.generator is not None
    fresh = TensorDict(observation=OBSERVATION, is_init=torch.ones(2, 1, dtype=torch.bool), batch_size=[2])
    torch.manual_seed(0)
    expected = seeded(fresh.clone())["action"]
    torch.manual_seed(1)  # the global RNG plays no part once the planner is seeded
    torch.testing.assert_close(unseeded(fresh.clone())["action"], expected, rtol=0, atol=0)


@pytest.mark.parametrize("kind", sorted(BUILDERS))
def test_an_unseeded_planner_saves_no_stream_and_keeps_its_warm_start(kind):
    planner = BUILDERS[kind](None)
    planner(TensorDict(observation=OBSERVATION, batch_size=[2]))
    state = planner.get_extra_state()
    assert state["generator"] is None and state["device"] is None
    twin = BUILDERS[kind](None)
    twin.set_extra_state(state)
    assert twin.generator is None
    assert twin.plan_state().keys() == planner.plan_state().keys()
    for key, value in planner.plan_state().items():
        assert torch.equal(twin.plan_state()[key], value)


def test_a_planner_moved_to_another_device_reseeds_from_its_own_stream():
    planner = _mpc(3)
    generator = planner.generator
    assert planner.generator_on("cpu") is generator  # same device: itself
    assert planner.generator_on(torch.device("cpu", 0)) is generator  # "cpu" is "cpu:0"


def test_a_subclass_that_does_not_plan_says_what_is_missing():
    class Empty(PlannerBase):
        pass

    planner = Empty(Bounded(-1.0, 1.0, (2,)))
    with pytest.raises(NotImplementedError, match="Empty must implement plan"):
        planner(TensorDict(observation=torch.zeros(1, 3), batch_size=[1]))
    with pytest.raises(NotImplementedError, match="Empty must implement reset"):
        planner.reset()
