"""The iLQG recipe: settings, a smoke run on each model, per-phase timings, exact resume."""
from __future__ import annotations

import pytest
import torch

from torchrl_mbrl.record import ConfigError, RunResults

# a cut-down planner for plumbing tests
TINY = ["horizon=5", "iterations=2", "num_trajectories=3", "frames_per_batch=50", "checkpoint_every=50"]


@pytest.mark.parametrize("override, message", [
    ("env=Pendulm", "env"),
    ("damping=5.0 max_damping=1.0", "damping=5.0: must lie in"),
    ("model=ensemble linearization=mjd", "linearization=mjd"),
    ("backward_budget=0", "backward_budget"),
    ("linearization=newton", "linearization"),
])
def test_bad_settings_are_refused_before_anything_runs(recipe_config, override, message):
    with pytest.raises(ConfigError, match=message):
        recipe_config("ilqg", ["run_dir=/tmp/unused", *override.split()])


def test_the_defaults_are_mbbls(recipe_config):
    cfg = recipe_config("ilqg", ["run_dir=/tmp/unused"])
    assert (cfg.horizon, cfg.iterations, cfg.num_trajectories, cfg.max_backtracks) == (20, 10, 10, 10)
    assert (cfg.damping, cfg.min_damping, cfg.max_damping, cfg.damping_factor) == (0.1, 1e-3, 1e10, 1.6)
    assert (cfg.backtrack_decay, cfg.accept_ratio, cfg.fd_eps, cfg.model) == (5.0, 0.01, 1e-6, "ground_truth")
    assert cfg.initial_multiplier == 0.1  # MBBL's episode reset, in effect
    # ours (recipes/README.md, deviations): the whole horizon, step sizes tried ten at a time
    assert (cfg.backward_budget, cfg.steps_per_pass) == (None, 10)
    ip = recipe_config("ilqg", ["run_dir=/tmp/unused", "env=InvertedPendulum"])
    assert (ip.total_steps, ip.frames_per_batch) == (2000, 100)  # MBBL's ilqr.sh


def test_smoke_on_the_true_dynamics_logs_each_phase(run_recipe, tmp_path, one_thread):
    result = run_recipe("ilqg", "env=MountainCar", *TINY, "total_steps=100", run_dir=tmp_path / "run")
    assert result.status == "finished" and result.env_steps == 100
    assert result.metrics["action_selections"] == 100
    logged = {p.stem for p in (tmp_path / "run" / "logs").rglob("*.csv")}
    assert {"linearize_s", "quadratize_s", "backward_s", "forward_s", "planning_s", "accepted_steps"} <= logged


def test_smoke_on_a_learned_ensemble(run_recipe, tmp_path, one_thread):
    result = run_recipe("ilqg", "env=Pendulum", "model=ensemble", *TINY, "total_steps=100", "init_random_steps=50",
                        "num_members=2", "hidden_sizes=[16,16]", "weight_decay=0", "model_epochs=1",
                        run_dir=tmp_path / "run")
    assert result.status == "finished" and result.env_steps == 100
    assert result.metrics["action_selections"] == 50  # the random steps are not planned
    assert len(list((tmp_path / "run" / "logs").rglob("model_fit_s.csv"))) == 1


def test_a_killed_run_resumes_exactly(run_recipe, tmp_path, monkeypatch, die_after, one_thread):
    # 200-step episodes, checkpoints every 50 steps: the run resumes inside an episode, with its candidates
    common = ["env=MountainCar", *TINY, "total_steps=250"]
    straight = run_recipe("ilqg", *common, run_dir=tmp_path / "straight")
    assert len(straight.episode_returns) == 1
    with monkeypatch.context() as patch:
        die_after(patch, 200)  # killed after the checkpoint at 150, inside the first episode: the steps since are redone
        with pytest.raises(KeyboardInterrupt):
            run_recipe("ilqg", *common, run_dir=tmp_path / "killed")
    resumed = run_recipe("ilqg", *common, "resume=true", run_dir=tmp_path / "killed")
    assert resumed.episode_returns == straight.episode_returns
    a = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=False)["objects"]["planner"]
    b = torch.load(tmp_path / "killed" / "checkpoint.pt", weights_only=False)["objects"]["planner"]
    assert torch.equal(a["_extra_state"]["actions"], b["_extra_state"]["actions"])
    assert RunResults.load(tmp_path / "killed" / "results.json").status == "finished"
