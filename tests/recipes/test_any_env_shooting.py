"""The shooting, MB-MF, iLQG, GPS and PILCO recipes on envs outside the suite: a Gymnasium id, a dm_control task
(both spellings), and envs registered with or without an analytic reward; and the one-line refusals where a recipe
needs what an env lacks (a settable simulator, an analytic reward, a fixed episode length)."""
from __future__ import annotations

from pathlib import Path

import pytest
import torch
from torchrl.envs import GymEnv, StepCounter, TransformedEnv

from torchrl_mbrl.bench.config import find_recipes
from torchrl_mbrl.envs import register_env, unregister_env
from torchrl_mbrl.recipe import ConfigError
from torchrl_mbrl.record import RunResults

# PETS-CEM at plumbing cost: a 2 x 32x32 ensemble, 32 candidates, 5 steps deep, one epoch per refit
TINY_PETS = ["total_steps=400", "init_random_steps=200", "frames_per_batch=200", "population=32", "num_elites=4",
             "cem_iterations=2", "horizon=5", "num_members=2", "hidden_sizes=[32,32]", "model_epochs=1",
             "weight_decay=0"]
SHORT = 20  # transitions per episode of the registered Pendulum (its StepCounter truncates there)
RECIPES = find_recipes(Path(__file__).resolve().parents[2] / "recipes")


class PendulumReward:
    """Gymnasium Pendulum's reward, r(o, a) = -(theta^2 + 0.1 theta_dot^2 + 0.001 u^2), counting its calls."""

    def __init__(self):
        self.calls = 0

    def __call__(self, observation, action, next_observation=None):
        self.calls += 1
        theta = torch.atan2(observation[..., 1], observation[..., 0])
        torque = action[..., 0].clamp(-2.0, 2.0)
        return -(theta**2 + 0.1 * observation[..., 2] ** 2 + 0.001 * torque**2).unsqueeze(-1)


def short_pendulum():
    return TransformedEnv(GymEnv("Pendulum-v1"), StepCounter(max_steps=SHORT))


@pytest.fixture
def registered():
    """``registered(name, **register_env_kwargs)``: a short Pendulum under ``name``, unregistered afterwards."""
    names = []

    def register(name, **kwargs):
        names.append(name)
        return register_env(name, short_pendulum, horizon=SHORT, early_termination=False, **kwargs)

    yield register
    for name in names:
        unregister_env(name)


def test_pets_cem_runs_on_a_gymnasium_env_and_learns_its_reward(run_recipe, recipe_config, tmp_path, monkeypatch):
    cfg = recipe_config("pets_cem", ["env=gym:Pendulum-v1", "run_dir=/tmp/unused"])
    assert (cfg.frames_per_batch, cfg.init_random_steps, cfg.cem_init_variance) == (200, 200, 1.0)  # env_overrides
    module, heads = RECIPES["pets_cem"].module(), []
    model_class = module.EnsembleWorldModel
    monkeypatch.setattr(module, "EnsembleWorldModel",
                        lambda *a, **kw: heads.append(kw["learn_reward"]) or model_class(*a, **kw))
    result = run_recipe("pets_cem", "env=gym:Pendulum-v1", "logger=csv", *TINY_PETS)
    assert result.status == "finished" and result.env_steps == 400 and result.episode_steps == [200, 400]
    assert heads == [True]  # no analytic reward: the ensemble learns it
    saved = RunResults.load(tmp_path / "pets_cem" / "results.json")
    assert saved.config["env"] == "gym:Pendulum-v1" and len(saved.episode_returns) == 2


def test_planner_bounds_follow_the_env_action_spec(recipe_config):
    """Gymnasium's Pendulum takes torques in [-2, 2]: the planner samples within those bounds."""
    module = RECIPES["pets_cem"].module()
    cfg = recipe_config("pets_cem", ["env=gym:Pendulum-v1", "run_dir=/tmp/unused"])
    env = module.make_real_env(cfg, module.get_task(cfg.env), 0, torch.device("cpu"))
    model = module.EnsembleWorldModel(3, 1, num_members=1, hidden_sizes=(8,), learn_reward=True)
    planner = module.MPCPlanner(module.ModelEnv(model, env=env), module.make_optimizer(cfg), horizon=3)
    assert planner.low.flatten().tolist() == [-2.0] and planner.high.flatten().tolist() == [2.0]


@pytest.mark.parametrize("env", ["dmc:cartpole-swingup", "dmc/cartpole-swingup"])
def test_a_dm_control_task_configures_under_both_spellings(recipe_config, env):
    pytest.importorskip("dm_control")
    cfg = recipe_config("pets_cem", [f"env={env}", "run_dir=/tmp/unused"])
    assert (cfg.action_repeat, cfg.frames_per_batch, cfg.horizon, cfg.init_random_steps) == (8, 125, 12, 125)
    with pytest.raises(ConfigError) as caught:
        recipe_config("pets_cem", [f"env={env}", "run_dir=/tmp/unused", "reward=analytic"])
    assert caught.value.problems == [f"reward=analytic: {env} has no analytic reward here; use reward=learned (or auto)"]


def test_a_registered_env_with_a_reward_plans_on_it(run_recipe, recipe_config, registered):
    reward = PendulumReward()
    registered("short-pendulum", reward=reward)
    assert recipe_config("pets_cem", ["env=short-pendulum", "reward=analytic", "run_dir=/tmp/unused"]).reward == "analytic"
    result = run_recipe("pets_cem", "env=short-pendulum", "reward=analytic", "logger=none", "total_steps=60",
                        "init_random_steps=20", "frames_per_batch=20", *TINY_PETS[3:])
    assert result.status == "finished" and result.episode_steps == [20, 40, 60]
    assert reward.calls > 0  # the planner scored its candidates with the registered reward


def test_a_registered_env_without_a_reward_learns_it(run_recipe, recipe_config, registered):
    registered("short-pendulum-unrewarded")
    with pytest.raises(ConfigError) as caught:
        recipe_config("pets_cem", ["env=short-pendulum-unrewarded", "reward=analytic", "run_dir=/tmp/unused"])
    assert caught.value.problems == [
        ("reward=analytic: short-pendulum-unrewarded has no analytic reward here; use reward=learned (or auto)")]
    result = run_recipe("pets_cem", "env=short-pendulum-unrewarded", "logger=none", "total_steps=40",
                        "init_random_steps=20", "frames_per_batch=20", *TINY_PETS[3:])
    assert result.status == "finished" and result.episode_steps == [20, 40]


def test_mb_mf_runs_on_a_registered_env_and_learns_its_reward(run_recipe, registered, monkeypatch):
    registered("short-pendulum-mbmf")
    module, heads = RECIPES["mb_mf"].module(), []
    model_class = module.EnsembleWorldModel
    monkeypatch.setattr(module, "EnsembleWorldModel",
                        lambda *a, **kw: heads.append(kw["learn_reward"]) or model_class(*a, **kw))
    result = run_recipe(
        "mb_mf", "env=short-pendulum-mbmf", "logger=none", "model_hidden_sizes=[16]", "population=20", "horizon=3",
        "bc_epochs=2", "bc_batch_size=10", "init_random_steps=20", "model_based_steps=40", "model_batch_steps=20",
        "dagger_iterations=1", "dagger_steps=20", "frames_per_batch=20", "relabel_chunk=20", "eval_episodes=1",
        "model_epochs=1", "buffer_size=100", "epochs=1", "value_epochs=1", "num_minibatches=1", "total_steps=100")
    assert result.status == "finished" and result.env_steps == 100 and heads == [True]


def test_ground_truth_planning_refuses_an_env_without_a_simulator(recipe_config):
    for variant in ("gt_cem", "gt_rs"):
        with pytest.raises(ConfigError) as caught:
            recipe_config(variant, ["env=gym:Pendulum-v1", "run_dir=/tmp/unused"])
        assert caught.value.problems == [
            ("model=ground_truth: gym:Pendulum-v1 has no settable simulator state to plan on (the suite's envs have "
             "one); use a learned model (--config-name pets_cem or pets_rs)")]


def test_an_unknown_env_is_refused_with_the_forms(recipe_config):
    for algo in ("pets_cem", "mb_mf", "ilqg", "gps", "pilco"):
        with pytest.raises(ConfigError) as caught:
            recipe_config(algo, ["env=gym/Pendulum-v1", "run_dir=/tmp/unused"])
        assert len(caught.value.problems) == 1
        assert caught.value.problems[0].startswith("env='gym/Pendulum-v1': unknown env 'gym/Pendulum-v1' (did you "
                                                   "mean 'gym:Pendulum-v1'?); expected a suite env"), algo


@pytest.mark.parametrize("algo, message", [
    ("ilqg", ("env=gym:Pendulum-v1: iLQG's cost is the env's analytic, differentiable reward, and this env has none; "
              "register the env with reward=... (torchrl_mbrl.envs.register_env)")),
    ("gps", ("env=gym:Pendulum-v1: GPS's cost is the env's analytic, differentiable reward, and this env has none; "
             "register the env with reward=... (torchrl_mbrl.envs.register_env)")),
    ("pilco", ("env=gym:Pendulum-v1: PILCO's reward is the env's analytic, differentiable reward, and this env has "
               "none; register the env with reward=... (torchrl_mbrl.envs.register_env)")),
])
def test_reward_differentiating_recipes_refuse_an_env_without_a_reward(recipe_config, algo, message):
    with pytest.raises(ConfigError) as caught:
        recipe_config(algo, ["env=gym:Pendulum-v1", "run_dir=/tmp/unused"])
    assert message in caught.value.problems


def test_ilqg_on_a_registered_env_needs_the_ensemble(recipe_config, registered):
    registered("short-pendulum-ilqg", reward=PendulumReward())
    with pytest.raises(ConfigError) as caught:
        recipe_config("ilqg", ["env=short-pendulum-ilqg", "run_dir=/tmp/unused"])
    assert caught.value.problems == [
        ("model=ground_truth: short-pendulum-ilqg has no settable simulator state to plan on (the suite's envs have "
         "one); use model=ensemble")]


def test_ilqg_plans_through_an_ensemble_on_a_registered_reward(run_recipe, registered):
    reward = PendulumReward()
    registered("short-pendulum-ilqg-ensemble", reward=reward)
    result = run_recipe("ilqg", "env=short-pendulum-ilqg-ensemble", "model=ensemble", "logger=none", "total_steps=40",
                        "init_random_steps=20", "frames_per_batch=20", "horizon=3", "iterations=1",
                        "num_trajectories=2", "num_members=2", "hidden_sizes=[16]", "model_epochs=1", "weight_decay=0")
    assert result.status == "finished" and result.episode_steps == [20, 40] and reward.calls > 0


def test_a_reward_of_the_next_observation_is_refused_where_the_cost_is_r_of_o_and_a(recipe_config, registered):
    registered("short-pendulum-next", reward=lambda observation, action, next_observation: observation[..., :1])
    for algo, what in (("ilqg", "iLQG's cost"), ("gps", "GPS's cost"), ("pilco", "PILCO's reward")):
        with pytest.raises(ConfigError) as caught:
            recipe_config(algo, ["env=short-pendulum-next", "run_dir=/tmp/unused"])
        assert any(p.startswith(f"env=short-pendulum-next: {what} is r(observation, action)")
                   for p in caught.value.problems), (algo, caught.value.problems)


def test_pilco_runs_on_a_registered_env_with_a_reward(run_recipe, registered):
    reward = PendulumReward()
    registered("short-pendulum-pilco", reward=reward)
    result = run_recipe("pilco", "env=short-pendulum-pilco", "logger=none", "total_steps=40", "num_inducing=10",
                        "model_iterations=5", "num_basis=3", "planning_horizon=5", "policy_iterations=2",
                        "initial_state_samples=10")
    assert result.status == "finished" and result.episode_steps == [20, 40] and reward.calls > 0


def test_gps_needs_a_fixed_episode_length(recipe_config):
    register_env("unbounded-pendulum", short_pendulum, reward=PendulumReward())  # no horizon, may terminate early
    try:
        with pytest.raises(ConfigError) as caught:
            recipe_config("gps", ["env=unbounded-pendulum", "run_dir=/tmp/unused"])
    finally:
        unregister_env("unbounded-pendulum")
    assert caught.value.problems == [
        ("env=unbounded-pendulum: GPS's local models are indexed by time step and need every episode to run a fixed "
         "horizon; register the env with horizon=... and early_termination=False")]


def test_gps_runs_on_a_registered_env_with_a_reward_and_a_fixed_horizon(run_recipe, registered):
    reward = PendulumReward()
    registered("short-pendulum-gps", reward=reward)
    result = run_recipe("gps", "env=short-pendulum-gps", "logger=none", "steps_per_iteration=40", "total_steps=40",
                        "policy_iterations=5", "policy_batch_size=20", "eval_episodes=0", "metric_stream=train",
                        "checkpoint_every=40")
    assert result.status == "finished" and result.env_steps == 40 and reward.calls > 0
