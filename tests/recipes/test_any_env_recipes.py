"""SAC, TD3, PPO, TRPO, SVG, ME-TRPO, SLBO and MB-MPO on env strings beyond the suite (``gym:<id>``,
``dmc:<domain>-<task>``, registered names): tiny runs that write their results, configurations, the actors on the
env's action bounds (and nothing changed on the suite's [-1, 1]), the learned reward, and every refusal."""
from __future__ import annotations

import copy
import re

import pytest
import torch
from torchrl.envs import GymEnv

from torchrl_mbrl.bench.config import find_recipes
from torchrl_mbrl.collectors import EnvResetSampler
from torchrl_mbrl.envs import TASK_FORMS, action_bounds, get_task, register_env, rescales_actions, unregister_env
from torchrl_mbrl.recipe.settings import ConfigError
from torchrl_mbrl.record import Run, RunResults
from torchrl_mbrl.trainers import DynamicsTrainer


def load_recipe(algo: str):
    return find_recipes()[algo].module()


def recorded_actions(monkeypatch) -> list[torch.Tensor]:
    """The actions of every batch the run records, as the collector stored them."""
    actions, record = [], Run.record
    monkeypatch.setattr(Run, "record", lambda self, batch: actions.append(batch.get("action").clone()) or record(self, batch))
    return actions


def test_sac_runs_on_gym_pendulum_with_actions_over_its_bounds(run_recipe, tmp_path, monkeypatch):
    actions = recorded_actions(monkeypatch)
    result = run_recipe("sac", "env=gym:Pendulum-v1", "logger=none", "total_steps=400", "init_random_steps=0",
                        "warmup_steps=200", "frames_per_batch=200", "eval_every=200", "eval_steps=200",
                        "hidden_sizes=[16]", "batch_size=32")
    assert result.status == "finished" and result.env_steps == 400 and len(result.episode_returns) == 2
    assert RunResults.load(tmp_path / "sac" / "results.json").env == "gym:Pendulum-v1"
    stacked = torch.cat(actions)
    # the squashed Gaussian spans Pendulum-v1's [-2, 2], not the suite's [-1, 1]
    assert stacked.abs().max() <= 2 and stacked.abs().max() > 1


def pendulum_reward(observation: torch.Tensor, action: torch.Tensor, next_observation: torch.Tensor) -> torch.Tensor:
    """Pendulum-v1's reward as a differentiable function: minus the cost of the state the action was taken in."""
    angle = torch.atan2(observation[..., 1], observation[..., 0])  # in [-pi, pi], 0 upright
    torque = action[..., 0].clamp(-2.0, 2.0)
    return -(angle**2 + 0.1 * observation[..., 2] ** 2 + 0.001 * torque**2).unsqueeze(-1)


def test_the_registered_reward_is_pendulums():
    env = GymEnv("Pendulum-v1")
    env.set_seed(0)
    steps = env.rollout(50)  # random actions
    expected = steps.get(("next", "reward"))
    assert torch.allclose(pendulum_reward(steps["observation"], steps["action"], steps["next", "observation"]), expected,
                          atol=1e-4)


@pytest.fixture
def registered_pendulum():
    """Pendulum-v1 registered twice with its reward: ``test_pendulum`` (horizon 200) and ``test_pendulum_unbounded``
    (no horizon); both unregistered afterwards. Yields the calls of the reward function (their batch shapes)."""
    calls = []

    def reward(observation, action, next_observation):
        calls.append(observation.shape[:-1])
        return pendulum_reward(observation, action, next_observation)

    register_env("test_pendulum", lambda: GymEnv("Pendulum-v1"), reward=reward, horizon=200)
    register_env("test_pendulum_unbounded", lambda: GymEnv("Pendulum-v1"), reward=reward, horizon=None)
    yield calls
    unregister_env("test_pendulum")
    unregister_env("test_pendulum_unbounded")


def built_models(monkeypatch) -> list:
    """The model of every DynamicsTrainer the run builds."""
    models, init = [], DynamicsTrainer.__init__
    monkeypatch.setattr(DynamicsTrainer, "__init__", lambda self, model, *a, **kw: models.append(model) or init(self, model, *a, **kw))
    return models


DYNA_TINY = {
    "me_trpo": ["random_paths=1", "onpolicy_paths=1", "num_members=2", "hidden_sizes=[16]", "model_epochs=5",
                "imagined_steps=400", "trpo_iterations=2", "policy_hidden_sizes=[8]"],
    "slbo": ["stage_steps=200", "hidden_sizes=[16]", "inner_rounds=2", "model_steps=3", "trpo_updates=2",
             "imagined_steps=200", "eval_steps=200", "value_epochs=1", "policy_hidden_sizes=[8]"],
    "mb_mpo": ["init_random_steps=200", "tasks=2", "num_members=2", "hidden_sizes=[16]", "model_epochs=3",
               "rollouts_per_task=2", "maml_steps=2", "imagined_horizon=20", "policy_hidden_sizes=[8]"],
}


def test_me_trpo_learns_the_reward_of_gym_pendulum_and_resumes_exactly(run_recipe, tmp_path, monkeypatch, die_after):
    common = ["env=gym:Pendulum-v1", "logger=csv", "checkpoint_every=400", *DYNA_TINY["me_trpo"], "total_steps=800"]
    with monkeypatch.context() as patch:
        models = built_models(patch)
        straight = run_recipe("me_trpo", *common, run_dir=tmp_path / "straight")
    assert straight.status == "finished" and straight.env_steps == 800 and len(straight.episode_returns) == 4
    assert [model.learns_reward for model in models] == [True]  # Pendulum-v1 has no reward function: the model learns it
    with monkeypatch.context() as patch:
        die_after(patch, 600)  # after the checkpoint at 400: steps 400-600 are lost and redone
        with pytest.raises(KeyboardInterrupt):
            run_recipe("me_trpo", *common, run_dir=tmp_path / "killed")
    resumed = run_recipe("me_trpo", *common, "resume=true", run_dir=tmp_path / "killed")
    assert resumed.status == "finished" and resumed.episode_returns == straight.episode_returns
    a = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=False)["objects"]
    b = torch.load(tmp_path / "killed" / "checkpoint.pt", weights_only=False)["objects"]
    for name in ("actor", "model"):
        assert a[name].keys() == b[name].keys() and all(torch.equal(a[name][k], b[name][k]) for k in a[name]), name
    for log in ("train/kl", "imagined/return"):  # the logs of the redone steps as the straight run wrote them
        straight_log = (tmp_path / "straight" / "logs" / "scalars" / f"{log}.csv").read_text()
        assert (tmp_path / "killed" / "logs" / "scalars" / f"{log}.csv").read_text() == straight_log, log


def test_svg_runs_on_gym_pendulum_with_the_models_reward(run_recipe, tmp_path, monkeypatch):
    svg = load_recipe("svg")
    rewards, model_reward = [], svg.ModelReward
    monkeypatch.setattr(svg, "ModelReward", lambda model: rewards.append(model) or model_reward(model))
    result = run_recipe("svg", "env=gym:Pendulum-v1", "logger=none", "total_steps=400", "warmup_steps=200",
                        "frames_per_batch=200", "batch_size=32", "utd_ratio=0.25", "hidden_sizes=[16]",
                        "model_hidden_sizes=[16]")
    assert result.status == "finished" and result.env_steps == 400 and len(result.episode_returns) == 2
    assert len(rewards) == 1 and rewards[0].learns_reward  # no analytic reward: r(o, a) is the model's head


def test_svgs_model_reward_passes_gradient_to_its_inputs_and_none_to_the_model():
    svg = load_recipe("svg")
    model = svg.EnsembleWorldModel(3, 1, num_members=1, hidden_sizes=(8,), probabilistic=True, learn_reward=True)
    parameters = dict(model.named_parameters())
    observation, action = torch.randn(5, 3, requires_grad=True), torch.randn(5, 1, requires_grad=True)
    reward = svg.ModelReward(model)(observation, action)
    assert reward.shape == (5, 1) and reward.requires_grad
    reward.sum().backward()
    assert observation.grad.abs().sum() > 0 and action.grad.abs().sum() > 0
    assert all(p.grad is None or not p.grad.any() for p in model.parameters())
    # the model keeps its own parameters (trainable, still those the optimiser holds)
    after = dict(model.named_parameters())
    assert after.keys() == parameters.keys() and all(after[k] is p and p.requires_grad for k, p in parameters.items())


@pytest.mark.parametrize("algo", ["mb_mpo", "slbo"])
def test_mb_mpo_and_slbo_run_on_a_registered_env_with_its_reward(run_recipe, tmp_path, monkeypatch, registered_pendulum,
                                                                   algo):
    models = built_models(monkeypatch)
    total = 600 if algo == "mb_mpo" else 400
    result = run_recipe(algo, "env=test_pendulum", "logger=none", *DYNA_TINY[algo], f"total_steps={total}")
    assert result.status == "finished" and result.env_steps == total
    assert result.episode_steps == list(range(200, total + 1, 200))
    assert RunResults.load(tmp_path / algo / "results.json").env == "test_pendulum"
    assert models and not any(model.learns_reward for model in models)  # the registered reward, not a learned one ...
    assert registered_pendulum  # ... which the imagination called


@pytest.mark.parametrize("env", ["gym:Pendulum-v1", "dmc:cartpole-swingup"])
def test_env_reset_sampler_resumes_its_draws(env):
    sampler = EnvResetSampler(get_task(env).make(seed=3))
    sampler(3)
    state = copy.deepcopy(sampler.state_dict())  # as a checkpoint holds it
    expected = sampler(4)
    fresh = EnvResetSampler(get_task(env).make(seed=0))
    assert not torch.equal(fresh(4), expected)  # another seed draws other starts ...
    fresh.load_state_dict(state)
    assert torch.equal(fresh(4), expected)  # ... until it loads the state
    assert expected.dtype == torch.float32 and expected.shape == (4, get_task(env).observation_dim)


def test_slbo_refuses_an_env_without_a_reward(recipe_config):
    with pytest.raises(ConfigError, match=r"env='gym:Pendulum-v1': SLBO's multi-step model loss .* cannot learn a reward"):
        recipe_config("slbo", ["env=gym:Pendulum-v1"])


@pytest.mark.parametrize(("algo", "recipe"), [("me_trpo", "ME-TRPO"), ("mb_mpo", "MB-MPO"), ("slbo", "SLBO")])
def test_dyna_recipes_refuse_an_env_without_a_horizon(recipe_config, registered_pendulum, algo, recipe):
    with pytest.raises(ConfigError, match=rf"env='test_pendulum_unbounded': {recipe} .* has none \(unbounded episodes\)"):
        recipe_config(algo, ["env=test_pendulum_unbounded"])


@pytest.mark.parametrize("algo", ["sac", "td3", "ppo", "trpo", "svg", "me_trpo", "slbo", "mb_mpo"])
def test_an_unknown_env_is_refused_naming_the_env_string_meant(recipe_config, algo):
    message = f"env='gym/Pendulum-v1': unknown env 'gym/Pendulum-v1' (did you mean 'gym:Pendulum-v1'?); expected {TASK_FORMS}"
    with pytest.raises(ConfigError, match=re.escape(message)):
        recipe_config(algo, ["env=gym/Pendulum-v1"])


def test_ppo_runs_on_gym_pendulum_clipped_to_its_bounds(run_recipe, tmp_path):
    result = run_recipe("ppo", "env=gym:Pendulum-v1", "logger=none", "total_steps=400", "frames_per_batch=200",
                        "hidden_sizes=[16]", "clip_actions=true")
    assert result.status == "finished" and result.env_steps == 400 and len(result.episode_returns) == 2
    assert (tmp_path / "ppo" / "results.json").exists()


@pytest.mark.parametrize("algo", ["td3", "trpo"])
@pytest.mark.parametrize("env", ["gym:InvertedPendulum-v5", "dmc:cartpole-swingup", "dmc/cartpole-swingup"])
def test_td3_and_trpo_configure_on_gym_and_dm_control(recipe_config, algo, env):
    assert recipe_config(algo, [f"env={env}"]).env == env


def test_td3s_actor_and_the_clip_follow_the_action_spec_and_leave_the_suite_as_it_was():
    td3 = load_recipe("td3")
    env = get_task("gym:InvertedPendulum-v5").make(seed=0)
    assert rescales_actions(env) and action_bounds(env) == (-3.0, 3.0)
    assert td3.ToBounds(*action_bounds(env))(torch.tensor([[-1.0], [0.0], [1.0]])).flatten().tolist() == [-3.0, 0.0, 3.0]
    suite_env = get_task("InvertedPendulum").make(seed=0)
    assert not rescales_actions(suite_env)
    assert action_bounds(suite_env) == (-1.0, 1.0)  # floats, as the suite's checkpoints hold them


def test_ppo_refuses_clip_actions_on_an_unbounded_action_spec():
    load_recipe("ppo")  # the recipe loads, its action_bounds is the library's

    class Unbounded:
        action_spec = torch.zeros(1)  # not a Bounded spec

    with pytest.raises(ValueError, match="clip_actions=true: the env's action spec .* has no bounds"):
        action_bounds(Unbounded(), needed_by="clip_actions=true")
