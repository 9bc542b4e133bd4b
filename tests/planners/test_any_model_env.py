"""Planners on any model env: the project's ModelEnv keeps its tensor fast path; a user's TorchRL
``ModelBasedEnvBase`` is planned through ``env.step`` on a batch of candidates; anything else is refused."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule, TensorDictSequential
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import GymEnv
from torchrl.envs.model_based import ModelBasedEnvBase

from torchrl_mbrl.envs.imagined import ModelEnv
from torchrl_mbrl.planners import CEMOptimizer, ILQRPlanner, MPCPlanner, RandomShootingOptimizer

A = torch.tensor([[1.0, 0.1], [0.0, 1.0]])
B = torch.tensor([[0.5], [1.0]])
ACTION_COST = 0.1


class LinearDynamics(torch.nn.Module):
    """``x' = A x + B u``."""

    def forward(self, observation, action):
        return observation @ A.T.to(observation) + action @ B.T.to(observation)


class QuadraticReward(torch.nn.Module):
    """``-|x'|^2 - c |u|^2``, scored on the next observation."""

    def forward(self, next_observation, action):
        return -(next_observation.pow(2).sum(-1, keepdim=True) + ACTION_COST * action.pow(2).sum(-1, keepdim=True))


class LinearSystemEnv(ModelBasedEnvBase):
    """What a TorchRL user writes: a world model of TensorDictModules and TorchRL's default ``_step``."""

    def __init__(self, batch_size=None, observation_key="observation", action_key="action"):
        world_model = TensorDictSequential(
            TensorDictModule(LinearDynamics(), in_keys=[observation_key, action_key], out_keys=[observation_key]),
            TensorDictModule(QuadraticReward(), in_keys=[observation_key, action_key], out_keys=["reward"]),
        )
        super().__init__(world_model, batch_size=batch_size)
        self.observation_key = observation_key
        self.observation_spec = Composite({observation_key: Unbounded((*self.batch_size, 2))}, shape=self.batch_size)
        self.action_spec = Composite({action_key: Bounded(-1.0, 1.0, (*self.batch_size, 1))}, shape=self.batch_size)
        self.reward_spec = Unbounded((*self.batch_size, 1))

    def _reset(self, tensordict=None, **kwargs):
        return TensorDict({self.observation_key: tensordict[self.observation_key]}, batch_size=tensordict.batch_size)


class LinearModel(torch.nn.Module):
    """The same system as a DynamicsModel, for the fast path."""

    def predict(self, observation, action):
        return LinearDynamics()(observation, action)


def fast_env() -> ModelEnv:
    reward = QuadraticReward()
    return ModelEnv(LinearModel(), reward=lambda obs, action, next_obs: reward(next_obs, action),
                    observation_spec=Unbounded((2,)), action_spec=Bounded(-1.0, 1.0, (1,)))


def optimal_sequence(x0: torch.Tensor, horizon: int, *, terminal: bool = False) -> torch.Tensor:
    """The open-loop optimum of the quadratic return: least squares over the stacked states ``x_1 .. x_H``
    (and, with ``terminal``, ``x_{H+1}`` after a zero action: iLQG's terminal cost ``-reward(x_H, 0)``)."""
    states = horizon + int(terminal)
    G, h = torch.zeros(2 * states, horizon), torch.zeros(2 * states)
    for t in range(states):
        h[2 * t:2 * t + 2] = torch.linalg.matrix_power(A, t + 1) @ x0
        for k in range(min(t + 1, horizon)):
            G[2 * t:2 * t + 2, k] = (torch.linalg.matrix_power(A, t - k) @ B)[:, 0]
    return -torch.linalg.solve(G.T @ G + ACTION_COST * torch.eye(horizon), G.T @ h)


START = torch.tensor([[0.2, 0.3], [0.5, -0.9]])


def test_cem_finds_the_optimal_first_action_on_a_user_model_env():
    optimum = torch.stack([optimal_sequence(x, 3) for x in START])
    assert bool((optimum.abs() < 1).all()) and bool((optimum[:, 0].abs() > 0.2).all())  # inside the bounds, off the centre
    planner = MPCPlanner(LinearSystemEnv(), CEMOptimizer(population=400, num_elites=40, iterations=10), horizon=3, seed=0)
    assert not planner.fast_path
    action = planner(TensorDict(observation=START, batch_size=[2]))["action"]
    torch.testing.assert_close(action[:, 0], optimum[:, 0], atol=0.03, rtol=0)


@pytest.mark.parametrize("particles", [1, 3])
def test_the_step_path_plans_as_the_fast_path_for_the_same_seed(particles):
    def plan(env):
        planner = MPCPlanner(env, CEMOptimizer(population=64, num_elites=8, iterations=3), horizon=4,
                             num_particles=particles, seed=3)
        first = planner(TensorDict(observation=START, batch_size=[2]))["action"]
        return first, planner(TensorDict(observation=START * 0.5, batch_size=[2]))["action"]  # warm-started

    fast, stepped = plan(fast_env()), plan(LinearSystemEnv())
    for a, b in zip(fast, stepped):
        torch.testing.assert_close(a, b)


def test_the_step_path_reads_and_writes_the_declared_keys():
    env = LinearSystemEnv(observation_key="state", action_key="force")
    planner = MPCPlanner(env, CEMOptimizer(population=64, num_elites=8, iterations=3), horizon=3, seed=0,
                         observation_key="state", action_key="force")
    assert planner.in_keys == ["state"] and planner.optional_in_keys == ["is_init"] and planner.out_keys == ["force"]
    out = planner(TensorDict(state=START, batch_size=[2]))  # only the required key
    reference = MPCPlanner(LinearSystemEnv(), CEMOptimizer(population=64, num_elites=8, iterations=3), horizon=3, seed=0)
    torch.testing.assert_close(out["force"], reference(TensorDict(observation=START, batch_size=[2]))["action"])
    # is_init drops the warm start of the rows it marks (their solve starts at the centre of the bounds again)
    previous, seen = planner._previous.clone(), {}
    optimize = planner.optimizer.optimize

    def spy(*args, init_mean, **kwargs):
        seen["init"] = init_mean
        return optimize(*args, init_mean=init_mean, **kwargs)

    planner.optimizer.optimize = spy
    planner(TensorDict(state=START, is_init=torch.tensor([[True], [False]]), batch_size=[2]))
    assert bool((seen["init"][0] == 0).all())
    torch.testing.assert_close(seen["init"][1, :-1], previous[1, 1:])


def test_the_action_bounds_come_from_the_env_spec():
    class Wide(LinearSystemEnv):
        def __init__(self):
            super().__init__()
            self.action_spec = Bounded(-3.0, 0.5, (1,))

    planner = MPCPlanner(Wide(), RandomShootingOptimizer(num_candidates=8), horizon=2, seed=0)
    assert planner.low.tolist() == [-3.0] and planner.high.tolist() == [0.5]
    seen = planner.plan(START)
    assert bool((seen >= -3.0).all()) and bool((seen <= 0.5).all())


class WallEnv(ModelBasedEnvBase):
    """``x' = x + u``, reward ``x'``, done once ``x' >= 2``; after the end it rewards NaN (a model off its data)."""

    def __init__(self):
        super().__init__(torch.nn.Identity())
        self.observation_spec = Composite(observation=Unbounded((1,)))
        self.action_spec = Bounded(-1.0, 1.0, (1,))
        self.reward_spec = Unbounded((1,))

    def _reset(self, tensordict=None, **kwargs):
        return TensorDict(observation=tensordict["observation"], batch_size=tensordict.batch_size)

    def _step(self, tensordict):
        obs = tensordict["observation"]
        was_done = tensordict.get("done", torch.zeros_like(obs, dtype=torch.bool))
        nxt = obs + tensordict["action"]
        done = was_done | (nxt >= 2)
        reward = torch.where(was_done, torch.full_like(nxt, float("nan")), nxt)
        return TensorDict(observation=nxt, reward=reward, done=done, terminated=done.clone(), batch_size=obs.shape[:-1])


def test_the_step_path_masks_rewards_after_done():
    planner = MPCPlanner(WallEnv(), RandomShootingOptimizer(num_candidates=2), horizon=4, seed=0)
    candidates = torch.tensor([[1.0] * 4, [0.5] * 4]).reshape(1, 2, 4, 1)
    returns = planner._returns(torch.zeros(1, 1), candidates)
    # 1 + 2 (done at 2; the NaN rewards after it count 0), and 0.5 + 1 + 1.5 + 2 (done at the last step)
    torch.testing.assert_close(returns, torch.tensor([[3.0, 5.0]]))
    assert planner.nonfinite_returns == 0
    # the fast path's "mask" handling gives the same returns
    env = ModelEnv(type("Add", (torch.nn.Module,), {"predict": lambda self, o, a: o + a})(),
                   reward=lambda o, a, n: n, termination=lambda n: n >= 2, termination_handling="mask",
                   observation_spec=Unbounded((1,)), action_spec=Bounded(-1.0, 1.0, (1,)))
    fast = MPCPlanner(env, RandomShootingOptimizer(num_candidates=2), horizon=4, seed=0)
    torch.testing.assert_close(fast._returns(torch.zeros(1, 1), candidates), returns)


def test_a_nan_return_on_the_step_path_ranks_last():
    class Holed(LinearSystemEnv):  # NaN reward wherever the first action is positive
        def _step(self, tensordict):
            out = super()._step(tensordict)
            hole = (tensordict["action"] > 0).expand_as(out["reward"])
            out.set("reward", torch.where(hole, torch.full_like(out["reward"], float("nan")), out["reward"]))
            return out

    planner = MPCPlanner(Holed(), RandomShootingOptimizer(num_candidates=64), horizon=1, seed=0)
    with pytest.warns(RuntimeWarning, match="non-finite"):
        action = planner(TensorDict(observation=torch.tensor([[-1.0, -1.0]]), batch_size=[1]))["action"]
    assert float(action) <= 0  # the unconstrained optimum is positive: the NaN region is skipped
    assert 0 < planner.nonfinite_returns < planner.evaluated_returns


def test_a_real_env_is_refused_naming_what_is_needed():
    with pytest.raises(TypeError, match=r"MPCPlanner plans on a model env: the project's ModelEnv \(fast path\) or a "
                                        r"TorchRL EnvBase that is not batch-locked \(env.batch_locked is False\), got "
                                        r"GymEnv \(batch-locked\)"):
        MPCPlanner(GymEnv("Pendulum-v1"), CEMOptimizer(population=8, num_elites=2))


def test_an_object_that_is_not_an_env_is_refused():
    with pytest.raises(TypeError, match=r"MPCPlanner plans on a model env: .* got object \(not a TorchRL EnvBase\)"):
        MPCPlanner(object(), CEMOptimizer(population=8, num_elites=2))


def test_an_env_with_a_batch_of_its_own_is_refused():
    with pytest.raises(TypeError, match=r"batch_size=\[\] .* got LinearSystemEnv with batch_size=\[3\]"):
        MPCPlanner(LinearSystemEnv(batch_size=[3]), CEMOptimizer(population=8, num_elites=2))


def test_an_action_key_the_env_does_not_take_is_refused():
    with pytest.raises(ValueError, match=r"action_key='torque', which LinearSystemEnv does not take; its actions: \['action'\]"):
        MPCPlanner(LinearSystemEnv(), CEMOptimizer(population=8, num_elites=2), action_key="torque")


def test_ilqr_refuses_an_env_and_names_the_model_it_needs():
    reward = QuadraticReward()
    with pytest.raises(TypeError, match=r"ILQRPlanner differentiates a dynamics model: .* got LinearSystemEnv \(a TorchRL env"):
        ILQRPlanner(LinearSystemEnv(), reward, Bounded(-1.0, 1.0, (1,)))
    with pytest.raises(TypeError, match=r"got object \(no predict method\)"):
        ILQRPlanner(object(), reward, Bounded(-1.0, 1.0, (1,)))


def test_ilqr_plans_on_the_model_behind_a_user_env():
    # the contract for iLQG: the model and a reward(observation, action), here the user env's own modules
    dynamics = LinearModel()
    reward = lambda obs, action: QuadraticReward()(dynamics.predict(obs, action), action)
    planner = ILQRPlanner(dynamics, reward, LinearSystemEnv().action_spec, horizon=3, iterations=5, num_trajectories=4,
                          seed=0, dtype=torch.float64)
    action = planner(TensorDict(observation=START.double(), batch_size=[2]))["action"]
    optimum = torch.stack([optimal_sequence(x, 3, terminal=True) for x in START])
    assert bool((optimum.abs() < 1).all())
    torch.testing.assert_close(action.float()[:, 0], optimum[:, 0], atol=1e-3, rtol=0)  # LQR is exact on a linear system


def test_torchrl_world_model_env_is_refused_for_its_fixed_batch():
    # TorchRL's WorldModelEnv cannot be built with batch_size=[] (it expands the action spec to the batch) and a
    # built one takes only its own batch, so no candidate batch fits it: refused in one line, not mid-plan
    from torchrl.envs.model_based import WorldModelEnv
    from torchrl.modules import WorldModel

    latent = TensorDictModule(torch.nn.Identity(), in_keys=["observation"], out_keys=["latent"])
    dynamics = TensorDictModule(LinearDynamics(), in_keys=["latent", "action"], out_keys=[("next", "latent")])
    reward = TensorDictModule(lambda x: -x.pow(2).sum(-1, keepdim=True), in_keys=[("next", "latent")],
                              out_keys=[("next", "reward")])
    env = WorldModelEnv(WorldModel(latent, dynamics, reward), base_env=LinearSystemEnv(),
                        observation_spec=Composite(latent=Unbounded((1, 2)), shape=(1,)), batch_size=[1])
    with pytest.raises(TypeError, match=r"batch_size=\[\] .* got WorldModelEnv with batch_size=\[1\]"):
        MPCPlanner(env, CEMOptimizer(population=8, num_elites=2), observation_key="latent")
