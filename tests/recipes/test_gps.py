"""The GPS recipe: settings, a smoke run on a MuJoCo env, exact resume, learning on Pendulum."""
from __future__ import annotations

import io
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_mbrl.bench.config import find_recipes
from torchrl_mbrl.recipe import ConfigError
from torchrl_mbrl.record import RunResults

RECIPES = find_recipes(Path(__file__).resolve().parents[2] / "recipes")

# two 200-step Pendulum episodes an iteration, a short S-step: plumbing only
TINY = ["steps_per_iteration=400", "policy_iterations=50", "checkpoint_every=400"]


@pytest.mark.parametrize("override, message", [
    ("env=Hoper", "env"),
    ("steps_per_iteration=500", "multiple of Pendulum's horizon 200"),
    ("steps_per_iteration=200", "at least two episodes"),
    ("total_steps=7000", "multiple of steps_per_iteration"),
    ("init_state=[1.0,0.0]", "init_state: 2 values"),
    ("step_rule=newton", "step_rule"),
    ("min_step_mult=2.0", "must hold 1"),
    ("metric_stream=eval eval_episodes=0", r"metric_stream=eval: needs evaluation episodes \(eval_episodes > 0\)"),
])
def test_bad_settings_are_refused_before_anything_runs(recipe_config, override, message):
    with pytest.raises(ConfigError, match=message):
        recipe_config("gps", ["run_dir=/tmp/unused", *override.split()])


def test_a_run_whose_local_models_cannot_fit_in_memory_is_refused_naming_the_size(recipe_config, monkeypatch):
    # Humanoid-ET: 999 steps of 769-dimensional joint covariances, five samples' 393 x 393 cost Hessians a step
    recipe = RECIPES["gps"].module()
    monkeypatch.setattr(recipe, "physical_memory_bytes", lambda: 16 * 2**30)
    with pytest.raises(ConfigError, match=r"env=Humanoid-ET: GPS's per-step local models would need about 23.9 GiB .* "
                                          r"more than this machine's 16.0 GiB"):
        recipe_config("gps", ["run_dir=/tmp/unused", "env=Humanoid-ET"])
    recipe_config("gps", ["run_dir=/tmp/unused", "env=SlimHumanoid-ET"])  # 0.6 GiB
    monkeypatch.setattr(recipe, "physical_memory_bytes", lambda: 128 * 2**30)
    recipe_config("gps", ["run_dir=/tmp/unused", "env=Humanoid-ET"])
    assert 0.9 < recipe.local_models_bytes("Humanoid-ET", 5000) / 2**30 / 24 < 1.1


def test_the_defaults_are_the_mdgps_examples(recipe_config):
    cfg = recipe_config("gps", ["run_dir=/tmp/unused"])
    assert (cfg.steps_per_iteration, cfg.kl_step, cfg.min_step_mult, cfg.max_step_mult) == (5000, 1.0, 0.5, 3.0)
    assert (cfg.init_var, cfg.init_stiffness, cfg.init_stiffness_vel, cfg.init_final_weight, cfg.init_dt) == (1.0, 1.0, 0.5, 50.0, 0.05)
    assert (cfg.dynamics_max_clusters, cfg.dynamics_min_samples_per_cluster, cfg.dynamics_max_samples) == (20, 40, 20)
    assert (cfg.dynamics_regularization, cfg.hidden_sizes, cfg.policy_iterations) == (1e-6, [40], 3000)
    assert (cfg.policy_lr, cfg.policy_batch_size, cfg.policy_weight_decay, cfg.noise_smoothing) == (1e-3, 25, 0.005, 2.0)
    assert (cfg.sample_on_policy, cfg.step_rule, cfg.init_state) == (False, "laplace", [1.0, 0.0, 0.0])  # MBBL's get_x0


def test_smoke_on_a_mujoco_env_logs_each_phase(run_recipe, tmp_path, one_thread):
    result = run_recipe("gps", "env=Reacher", "steps_per_iteration=100", "policy_iterations=20", "total_steps=200",
                        run_dir=tmp_path / "run")
    assert result.status == "finished" and result.env_steps == 200 and len(result.episode_returns) == 4
    assert len(result.eval_returns) == 2  # one noiseless policy episode per iteration
    logged = {p.stem for p in (tmp_path / "run" / "logs").rglob("*.csv")}
    assert {"sampling_s", "dynamics_fit_s", "c_step_s", "s_step_s", "eta", "kl", "kl_step", "step_mult"} <= logged


def test_on_an_early_terminating_env_every_episode_runs_the_horizon(run_recipe, tmp_path, one_thread):
    # the original's agent stepped through `done`: the time-indexed fits need whole episodes
    result = run_recipe("gps", "env=Hopper-ET", "steps_per_iteration=2000", "policy_iterations=10", "total_steps=2000",
                        "eval_episodes=0", run_dir=tmp_path / "run")
    assert result.status == "finished" and result.episode_lengths == [1000, 1000]


def test_a_killed_run_resumes_exactly(run_recipe, tmp_path, monkeypatch, die_after, one_thread):
    common = ["env=Pendulum", *TINY, "total_steps=1200", "sample_on_policy=true"]
    straight = run_recipe("gps", *common, run_dir=tmp_path / "straight")
    with monkeypatch.context() as patch:
        die_after(patch, 1200)  # killed in the third iteration, after the checkpoint at 800
        with pytest.raises(KeyboardInterrupt):
            run_recipe("gps", *common, run_dir=tmp_path / "killed")
    resumed = run_recipe("gps", *common, "resume=true", run_dir=tmp_path / "killed")
    assert resumed.episode_returns == straight.episode_returns
    assert resumed.eval_returns == straight.eval_returns
    a = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=False)["objects"]
    b = torch.load(tmp_path / "killed" / "checkpoint.pt", weights_only=False)["objects"]
    assert torch.equal(a["controller"]["K"], b["controller"]["K"])
    assert all(torch.equal(a["network"][k], b["network"][k]) for k in a["network"])
    assert RunResults.load(tmp_path / "killed" / "results.json").status == "finished"


def test_the_checkpoint_opens_without_the_recipe(run_recipe, tmp_path, one_thread):
    # reliability probe 49: the checkpoint pickled the recipe's own classes, so only the recipe script could open it
    run_recipe("gps", "env=Pendulum", *TINY, "total_steps=800", run_dir=tmp_path / "run")
    path = tmp_path / "run" / "checkpoint.pt"
    script = f"import torch; print(sorted(torch.load({str(path)!r}, weights_only=False)['objects']))"
    opened = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=tmp_path)
    assert opened.returncode == 0, opened.stderr
    objects = torch.load(path, weights_only=False)["objects"]
    previous = objects["progress"]["previous"]
    assert set(previous) == {"dynamics", "cost", "policy_linearization", "controller", "sample_cost"}
    buffer = io.BytesIO()
    torch.save(objects, buffer)  # the recipe's state alone: tensors, numbers and dicts only
    buffer.seek(0)
    reopened = torch.load(buffer, weights_only=True)
    assert torch.equal(reopened["progress"]["previous"]["dynamics"]["F"], previous["dynamics"]["F"])


def test_gps_learns_pendulum_in_three_iterations(run_recipe, tmp_path, one_thread):
    # the recipe's defaults; after three iterations (15,000 steps) the noiseless policy scored 146.8, 175.7 and
    # 124.3 on seeds 0-2, and the controller's samples went from -419.0, -498.9, -335.6 (first iteration) to 122.3,
    # 103.2, 133.2 (third) (random: about -200; the paper's GPS at 200k steps: 162.7 +- 7.6)
    result = run_recipe("gps", "env=Pendulum", "total_steps=15000", "seed=0", run_dir=tmp_path / "run")
    assert result.eval_returns[-1] > 50.0
    first, last = result.episode_returns[:25], result.episode_returns[-25:]  # the controller's samples improve too
    assert sum(last) / 25 > sum(first) / 25 + 200.0
