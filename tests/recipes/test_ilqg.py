"""The iLQG recipe: settings, a smoke run on each model, per-phase timings, exact resume."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch

from torchrl_mbrl.recipe import ConfigError
from torchrl_mbrl.record import Run, RunResults

# a cut-down planner for plumbing tests
TINY = ["horizon=5", "iterations=2", "num_trajectories=3", "frames_per_batch=50", "checkpoint_every=50"]


@pytest.mark.parametrize("override, message", [
    ("env=Pendulm", "env"),
    ("damping=5.0 max_damping=1.0", "damping=5.0: must lie in"),
    ("model=ensemble linearization=mjd", "linearization=mjd"),
    ("backward_budget=0", "backward_budget"),
    ("linearization=newton", "linearization"),
    # reliability probes 20 and 21: refused up front, not a traceback mid-run or a run without an episode
    ("linearization=mjd", "linearization=mjd: not for env=Pendulum: method='mjd' needs a MuJoCo ground truth"),
    ("env=InvertedPendulum linearization=autograd", "linearization=autograd: not for env=InvertedPendulum"),
    ("total_steps=199", r"total_steps=199: less than one Pendulum episode \(200 steps\)"),
    ("env=HalfCheetah total_steps=200", r"total_steps=200: less than one HalfCheetah episode \(1000 steps\)"),
    ("model=ensemble init_random_steps=1000 total_steps=1000", "init_random_steps=1000: not below total_steps=1000"),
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
    result = run_recipe("ilqg", "env=MountainCar", *TINY, "total_steps=200", run_dir=tmp_path / "run")
    assert result.status == "finished" and result.env_steps == 200
    assert result.metrics["action_selections"] == 200
    logged = {p.stem for p in (tmp_path / "run" / "logs").rglob("*.csv")}
    assert {"linearize_s", "quadratize_s", "backward_s", "forward_s", "planning_s", "accepted_steps"} <= logged


def test_smoke_on_a_learned_ensemble(run_recipe, tmp_path, one_thread):
    result = run_recipe("ilqg", "env=Pendulum", "model=ensemble", *TINY, "total_steps=200", "init_random_steps=150",
                        "num_members=2", "hidden_sizes=[16,16]", "weight_decay=0", "model_epochs=1",
                        run_dir=tmp_path / "run")
    assert result.status == "finished" and result.env_steps == 200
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


def test_the_true_model_checkpoints_and_logs_at_its_cadence_from_the_start(run_recipe, tmp_path, monkeypatch, one_thread):
    # reliability probe 11: init_random_steps (1000 by default) is the ensemble's; on the true model it made the
    # first 1000 steps one batch, with no checkpoint, results or log row before its end
    saved_at = []
    original = Run.checkpoint
    monkeypatch.setattr(Run, "checkpoint", lambda self, state: (saved_at.append(self.env_steps), original(self, state)))
    result = run_recipe("ilqg", "env=Pendulum", *TINY, "total_steps=200", run_dir=tmp_path / "run")
    assert result.status == "finished" and result.env_steps == 200
    assert saved_at == [50, 100, 150, 200]
    rows = (tmp_path / "run" / "logs" / "scalars" / "time" / "planning_s.csv").read_text().split()
    assert [row.split(",")[0] for row in rows] == ["step", "50", "100", "150", "200"]


def test_the_accepted_share_after_a_resume_is_the_batchs_own(run_recipe, tmp_path, monkeypatch, die_after, one_thread):
    # reliability probe 10: the first batch after a resume logged the share since the process started
    common = ["env=Pendulum", *TINY, "total_steps=400", "logger=csv", "init_random_steps=0"]
    run_recipe("ilqg", *common, run_dir=tmp_path / "straight")
    with monkeypatch.context() as patch:
        die_after(patch, 250)  # after the checkpoint at 200, an episode's end
        with pytest.raises(KeyboardInterrupt):
            run_recipe("ilqg", *common, run_dir=tmp_path / "killed")
    run_recipe("ilqg", *common, "resume=true", run_dir=tmp_path / "killed")
    share = lambda run: (tmp_path / run / "logs" / "scalars" / "plan" / "accepted_steps.csv").read_text().split()  # noqa: E731
    assert len(share("straight")) == 9 and share("killed") == share("straight")  # the header and 8 batches


def test_an_impossible_linearization_exits_2_with_one_line(tmp_path):
    # reliability probe 20: linearization=mjd on a classic env was a traceback with exit status 1
    script = Path(__file__).resolve().parents[2] / "recipes" / "ilqg" / "ilqg.py"
    done = subprocess.run([sys.executable, str(script), "env=Pendulum", "linearization=mjd", f"run_dir={tmp_path / 'run'}"],
                          capture_output=True, text=True)
    assert done.returncode == 2, done.stderr
    assert "linearization=mjd: not for env=Pendulum" in done.stderr and "Traceback" not in done.stderr
    assert not (tmp_path / "run" / "results.json").exists()
