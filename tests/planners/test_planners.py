"""Planners: optimiser semantics (bounds, elites, smoothing, warm start), particles, batching, precision."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_mbrl.envs import GroundTruthDynamics, ImaginedEnv
from torchrl_mbrl.modules import EnsembleWorldModel
from torchrl_mbrl.planners import CEMOptimizer, MPCPlanner, RandomShootingOptimizer, truncated_normal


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
    env = ImaginedEnv(GroundTruthDynamics("Pendulum"), "Pendulum")
    return MPCPlanner(env, CEMOptimizer(population=64, num_elites=8, iterations=3), horizon=8, seed=0, **kw)


def test_planner_batches_start_states_and_clips_actions():
    planner = _pendulum_planner()
    obs = torch.tensor([[1.0, 0.0, 0.0], [-1.0, 0.0, 2.0], [0.0, 1.0, -3.0]])
    td = planner(TensorDict(observation=obs, batch_size=[3]))
    assert td["action"].shape == (3, 1) and td["action"].abs().max() <= 1
    assert planner._previous.shape == (3, 8, 1)


def test_warm_start_shifts_the_previous_solution_and_reset_clears_it():
    planner = _pendulum_planner()
    inits = []
    original = planner.optimizer.optimize

    def spy(*args, init_mean=None, **kw):
        inits.append(init_mean)
        return original(*args, init_mean=init_mean, **kw)

    planner.optimizer.optimize = spy
    td = TensorDict(observation=torch.tensor([[1.0, 0.0, 0.0]]), batch_size=[1])
    planner(td.clone())
    first = planner._previous.clone()
    planner(td.clone())
    assert inits[0] is None
    torch.testing.assert_close(inits[1][..., :-1, :], first[..., 1:, :])
    assert (inits[1][..., -1, :] == 0).all()
    planner(td.clone().set("is_init", torch.ones(1, 1, dtype=torch.bool)))  # episode start: no warm start
    assert inits[2] is None
    planner.reset()
    planner(td.clone())
    assert inits[3] is None


@pytest.mark.parametrize("propagation", ["fixed_model", "expectation"])
def test_deduplicated_particles_give_the_full_average(propagation):
    torch.manual_seed(0)
    model = EnsembleWorldModel(3, 1, num_members=5, hidden_sizes=(16,), propagation=propagation)
    env = ImaginedEnv(model, "Pendulum")
    planner = MPCPlanner(env, RandomShootingOptimizer(8), horizon=4, num_particles=20)
    obs = torch.randn(2, 3)
    cands = torch.rand(2, 8, 4, 1) * 2 - 1
    fast = planner._returns(obs, cands)
    full = env.imagine(obs[:, None, None].expand(2, 8, 20, 3), cands[:, :, None].expand(2, 8, 20, 4, 1)).mean(-1)
    torch.testing.assert_close(fast, full)
    assert planner._dedupe_particles()[0] == (5 if propagation == "fixed_model" else 1)


def test_stochastic_particles_are_all_evaluated():
    model = EnsembleWorldModel(3, 1, num_members=5, hidden_sizes=(16,), propagation="fixed_model", probabilistic=True, sample_aleatoric=True)
    planner = MPCPlanner(ImaginedEnv(model, "Pendulum"), RandomShootingOptimizer(8), horizon=4, num_particles=20)
    assert planner._dedupe_particles() is None


def test_bfloat16_planning_matches_float32_and_restores_the_model():
    torch.manual_seed(0)
    model = EnsembleWorldModel(3, 1, num_members=2, hidden_sizes=(32,))
    env = ImaginedEnv(model, "Pendulum")
    obs, cands = torch.randn(4, 3), torch.rand(4, 16, 6, 1) * 2 - 1
    planner = MPCPlanner(env, RandomShootingOptimizer(16), horizon=6, autocast=True)
    ref = MPCPlanner(env, RandomShootingOptimizer(16), horizon=6)._returns(obs, cands)
    model.autocast = True
    low = planner._returns(obs, cands)
    model.autocast = False
    torch.testing.assert_close(low, ref, rtol=0.05, atol=0.2)
    planner.plan(obs)
    assert model.autocast is False  # the planner's setting applies only while planning


def test_gt_cem_balances_the_pendulum_upright_state():
    """Pendulum's reward peaks hanging down (theta = pi): from there the planner should stay."""
    planner = _pendulum_planner()
    obs = torch.tensor([[-1.0, 0.0, 0.0]])
    action = planner(TensorDict(observation=obs, batch_size=[1]))["action"]
    assert action.abs().item() < 0.5
