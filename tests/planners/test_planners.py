"""Planners: optimiser semantics (bounds, elites, smoothing, warm start), particles, batching, precision."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_mbrl.modules import EnsembleWorldModel
from torchrl_mbrl.planners import CEMOptimizer, MPCPlanner, RandomShootingOptimizer, truncated_normal
from torchrl_mbrl.suite import ground_truth_dynamics, imagined_env


def quadratic(target):
    return lambda a: -(a - target).pow(2).sum((-2, -1))


def test_truncated_normal_stays_within_two_std():
    mean, std = torch.zeros(4, 3, 2), torch.full((4, 3, 2), 0.5)
    x = truncated_normal(mean, std, (5000,), generator=torch.Generator().manual_seed(0))
    assert x.shape == (4, 5000, 3, 2)
    assert x.abs().max() <= 1.0 + 1e-6 and x.abs().max() > 0.95
    assert abs(x.std().item() - 0.5 * 0.8796) < 0.01  # std of N(0,1) truncated at +-2 is 0.8796


def test_random_shooting_samples_within_bounds_and_picks_the_best():
    seen = []

    def objective(a):
        seen.append(a)
        return quadratic(0.3)(a)

    best = RandomShootingOptimizer(num_candidates=500).optimize(objective, (2,), 3, 2, -1.0, 1.0)
    (cands,) = seen
    assert cands.shape == (2, 500, 3, 2) and cands.min() >= -1 and cands.max() <= 1
    assert (cands.reshape(-1) < -0.5).float().mean() > 0.2  # uniform over the whole box
    scores = quadratic(0.3)(cands)
    torch.testing.assert_close(best, cands[torch.arange(2), scores.argmax(-1)])


def test_cem_respects_bounds_and_converges():
    samples = []

    def objective(a):
        samples.append(a)
        return quadratic(0.95)(a)  # optimum near the upper bound

    torch.manual_seed(0)
    best = CEMOptimizer(population=300, num_elites=30, iterations=8, alpha=0.1).optimize(objective, (3,), 4, 1, -1.0, 1.0)
    assert all(s.min() >= -1.0 and s.max() <= 1.0 for s in samples)  # variance capped by the bound distance
    assert (best - 0.95).abs().max() < 0.1
    assert len(samples) <= 8


def test_cem_smoothing_and_early_stop():
    calls = []

    def flat(a):  # every sample equal: elites = any 2; new mean/var come from them
        calls.append(a)
        return torch.zeros(a.shape[:-2])

    opt = CEMOptimizer(population=10, num_elites=10, iterations=50, alpha=0.5, init_variance=0.25, min_variance=0.2)
    opt.optimize(flat, (), 2, 1, -1.0, 1.0)
    assert 1 <= len(calls) < 50  # stopped early once the variance fell below min_variance


def test_bad_optimizer_settings():
    with pytest.raises(ValueError, match="num_elites"):
        CEMOptimizer(population=10, num_elites=20)
    with pytest.raises(ValueError, match="num_candidates"):
        RandomShootingOptimizer(num_candidates=0)


def _pendulum_planner(**kw):
    env = imagined_env(ground_truth_dynamics("Pendulum"), "Pendulum")
    return MPCPlanner(env, CEMOptimizer(population=64, num_elites=8, iterations=3), horizon=8, seed=0, **kw)


def test_planner_batches_start_states_and_clips_actions():
    planner = _pendulum_planner()
    obs = torch.tensor([[1.0, 0.0, 0.0], [-1.0, 0.0, 2.0], [0.0, 1.0, -3.0]])
    td = planner(TensorDict(observation=obs, batch_size=[3]))
    assert td["action"].shape == (3, 1) and td["action"].abs().max() <= 1
    assert planner._previous.shape == (3, 8, 1)


def _spy_inits(planner):
    inits = []
    original = planner.optimizer.optimize

    def spy(*args, init_mean=None, **kw):
        inits.append(None if init_mean is None else init_mean.clone())
        return original(*args, init_mean=init_mean, **kw)

    planner.optimizer.optimize = spy
    return inits


def test_warm_start_shifts_the_previous_solution_and_reset_clears_it():
    planner = _pendulum_planner()
    inits = _spy_inits(planner)
    td = TensorDict(observation=torch.tensor([[1.0, 0.0, 0.0]]), batch_size=[1])
    planner(td.clone())
    first = planner._previous.clone()
    planner(td.clone())
    assert inits[0] is None
    torch.testing.assert_close(inits[1][..., :-1, :], first[..., 1:, :])
    assert (inits[1][..., -1, :] == 0).all()
    planner(td.clone().set("is_init", torch.ones(1, 1, dtype=torch.bool)))  # episode start: no warm start
    assert (inits[2] == 0).all()  # the centre of the bounds, as a fresh solve
    planner.reset()
    planner(td.clone())
    assert inits[3] is None


def test_is_init_resets_only_its_own_row():
    planner = _pendulum_planner()
    inits = _spy_inits(planner)
    obs = torch.tensor([[1.0, 0.0, 0.0], [0.0, 1.0, 1.0], [-1.0, 0.0, 2.0]])
    planner(TensorDict(observation=obs, batch_size=[3]))
    previous = planner._previous.clone()
    is_init = torch.tensor([[False], [True], [False]])
    planner(TensorDict(observation=obs, is_init=is_init, batch_size=[3]))
    init = inits[1]
    assert (init[1] == 0).all()  # the row that starts an episode
    torch.testing.assert_close(init[[0, 2], :-1], previous[[0, 2], 1:])  # the others keep their warm start
    assert planner.in_keys == ["observation"] and planner.optional_in_keys == ["is_init"]


@pytest.mark.parametrize("propagation", ["fixed_model", "expectation"])
def test_deduplicated_particles_give_the_full_average(propagation):
    torch.manual_seed(0)
    model = EnsembleWorldModel(3, 1, num_members=5, hidden_sizes=(16,), propagation=propagation)
    env = imagined_env(model, "Pendulum")
    planner = MPCPlanner(env, RandomShootingOptimizer(8), horizon=4, num_particles=20)
    obs = torch.randn(2, 3)
    cands = torch.rand(2, 8, 4, 1) * 2 - 1
    fast = planner._returns(obs, cands)
    full = env.imagine(obs[:, None, None].expand(2, 8, 20, 3), cands[:, :, None].expand(2, 8, 20, 4, 1)).mean(-1)
    torch.testing.assert_close(fast, full)
    assert model.distinct_particles(20).numel() == (5 if propagation == "fixed_model" else 1)


def test_particles_the_model_cannot_merge_are_all_evaluated():
    model = EnsembleWorldModel(3, 1, num_members=5, hidden_sizes=(16,), propagation="fixed_model", probabilistic=True, sample_aleatoric=True)
    assert model.distinct_particles(20) is None
    model.sample_aleatoric = False
    assert model.distinct_particles(7) is None  # 7 particles over 5 members: candidates meet different members
    assert model.distinct_particles(3) is None  # fewer particles than members: nothing to merge
    assert model.distinct_particles(10).numel() == 5
    assert ground_truth_dynamics("Pendulum").distinct_particles(20).numel() == 1

    class Opaque(torch.nn.Module):  # no distinct_particles: nothing is merged
        def predict(self, observation, action):
            return observation

    calls = []
    env = imagined_env(Opaque(), "Pendulum")
    original = env.imagine
    env.imagine = lambda obs, actions, **kw: calls.append(obs.shape) or original(obs, actions, **kw)
    with torch.no_grad():  # as plan() calls it
        MPCPlanner(env, RandomShootingOptimizer(8), horizon=4, num_particles=6)._returns(torch.randn(2, 3), torch.rand(2, 8, 4, 1))
    assert calls == [torch.Size([2, 8, 6, 3])]


@pytest.mark.filterwarnings("ignore:autocast=True on a cpu without native bfloat16")
def test_bfloat16_planning_is_the_env_setting_and_matches_float32():
    torch.manual_seed(0)
    model = EnsembleWorldModel(3, 1, num_members=2, hidden_sizes=(32,))
    obs, cands = torch.randn(4, 3), torch.rand(4, 16, 6, 1) * 2 - 1
    ref = MPCPlanner(imagined_env(model, "Pendulum"), RandomShootingOptimizer(16), horizon=6)._returns(obs, cands)
    low = MPCPlanner(imagined_env(model, "Pendulum", autocast=True), RandomShootingOptimizer(16), horizon=6)._returns(obs, cands)
    assert not torch.equal(low, ref)  # autocast really ran
    torch.testing.assert_close(low, ref, rtol=0.05, atol=0.2)


@pytest.mark.parametrize("propagation", ["random_model", "distribution"])
def test_the_planner_seed_covers_the_models_draws(propagation):
    model = EnsembleWorldModel(3, 1, num_members=5, hidden_sizes=(16,), probabilistic=True, propagation=propagation,
                               sample_aleatoric=True)
    obs = torch.randn(2, 3)

    def plan(seed, global_seed):
        torch.manual_seed(global_seed)  # the global RNG must not matter
        planner = MPCPlanner(imagined_env(model, "Pendulum"), CEMOptimizer(32, 4, iterations=2), horizon=4,
                             num_particles=4, seed=seed)
        return planner.plan(obs)

    torch.testing.assert_close(plan(0, 1), plan(0, 2), rtol=0, atol=0)
    assert not torch.equal(plan(0, 1), plan(1, 1))


def test_gt_cem_balances_the_pendulum_upright_state():
    """Pendulum's reward peaks hanging down (theta = pi): from there the planner should stay."""
    planner = _pendulum_planner()
    obs = torch.tensor([[-1.0, 0.0, 0.0]])
    action = planner(TensorDict(observation=obs, batch_size=[1]))["action"]
    assert action.abs().item() < 0.5


class PendulumV1(torch.nn.Module):
    """Gymnasium's Pendulum-v1 physics, written by hand in torch (a user's own model of their own task)."""

    def predict(self, observation, action):
        cos, sin, thdot = observation.unbind(-1)
        th, u = torch.atan2(sin, cos), action[..., 0].clamp(-2.0, 2.0)
        thdot = (thdot + (3 * 10.0 / 2 * torch.sin(th) + 3.0 * u) * 0.05).clamp(-8.0, 8.0)
        th = th + thdot * 0.05
        return torch.stack([th.cos(), th.sin(), thdot], -1)


def pendulum_v1_cost(observation, action):
    cos, sin, thdot = observation.unbind(-1)
    return -(torch.atan2(sin, cos) ** 2 + 0.1 * thdot**2 + 0.001 * action[..., 0].clamp(-2, 2) ** 2).unsqueeze(-1)


def test_mpc_swings_up_a_plain_torchrl_gym_env():
    """MPCPlanner on TorchRL's GymEnv (Gymnasium Pendulum-v1): its own specs (torque in [-2, 2]), a hand-written
    model and a hand-written reward module; nothing of the MBBL suite."""
    from torchrl.envs import GymEnv

    from torchrl_mbrl.envs import ModelEnv

    gym = GymEnv("Pendulum-v1")
    reward = TensorDictModule(pendulum_v1_cost, in_keys=["observation", "action"], out_keys=["reward"])
    planner = MPCPlanner(ModelEnv(PendulumV1(), reward=reward, env=gym),
                         CEMOptimizer(population=100, num_elites=10, iterations=4), horizon=20, seed=0)
    returns = []
    for seed in (0, 1):
        gym.set_seed(seed)
        planner.reset()
        td = gym.rollout(200, planner)
        assert td["action"].abs().max() <= 2.0
        returns.append(float(td["next", "reward"].sum()))
    torch.manual_seed(0)
    random = [float(gym.rollout(200)["next", "reward"].sum()) for _ in range(3)]
    # random torques score about -1200; swinging up and holding the top about -150 to -400
    assert min(returns) > -500 and max(random) < -700, (returns, random)
