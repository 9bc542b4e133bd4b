"""The SVG(1) recipe: a smoke run with its stored behaviour statistics, exact resume, a NaN reward kept out of the
buffer, and learning on Pendulum."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from torchrl_mbrl.finite import nonfinite_tensors
from torchrl_mbrl.record import RunResults

TINY = ["total_steps=400", "warmup_steps=200", "frames_per_batch=200", "batch_size=32", "utd_ratio=0.25",
        "hidden_sizes=[32,32]", "model_hidden_sizes=[32]"]


def test_smoke(run_recipe, tmp_path):
    result = run_recipe("svg", "env=Pendulum", "logger=csv", *TINY, "eval_every=200", "eval_steps=200")
    assert result.status == "finished" and result.env_steps == 400
    assert result.episode_steps == [200, 400] and len(result.eval_returns) == 2
    saved = RunResults.load(tmp_path / "svg" / "results.json")
    assert saved.algorithm == "svg" and saved.metric_stream == "train" and saved.metrics["action_selections"] == 400
    scalars = tmp_path / "svg" / "logs" / "scalars"
    for name in ("loss_actor", "loss_value", "loss_model", "importance_weight", "clip_fraction"):
        assert (scalars / "train" / f"{name}.csv").read_text().startswith("step,value\n400,"), name  # the updates after warm-up
    # the buffer holds what the loss needs: the behaviour policy's log-probability, loc and scale of every action
    stored = torch.load(tmp_path / "svg" / "checkpoint.pt", weights_only=False)["objects"]["buffer"]["_storage"]["_storage"]
    assert {"action_log_prob", "loc", "scale", "next.terminated"} <= set(stored) and len(stored["loc"]) == 400


def test_a_terminating_env_runs(run_recipe):
    result = run_recipe("svg", "env=Hopper-ET", "logger=none", *TINY)
    assert result.status == "finished" and result.env_steps == 400 and len(result.episode_returns) > 2


def test_resume_continues_exactly(run_recipe, tmp_path, monkeypatch, die_after):
    common = ["env=Pendulum", "logger=csv", "checkpoint_every=400", *TINY, "total_steps=800"]
    straight = run_recipe("svg", *common, run_dir=tmp_path / "straight")
    with monkeypatch.context() as patch:
        die_after(patch, 600)  # after the checkpoint at 400: steps 400-600 are lost and redone
        with pytest.raises(KeyboardInterrupt):
            run_recipe("svg", *common, run_dir=tmp_path / "killed")
    resumed = run_recipe("svg", *common, "resume=true", run_dir=tmp_path / "killed")
    assert resumed.episode_returns == straight.episode_returns
    a = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=False)["objects"]["loss"]
    b = torch.load(tmp_path / "killed" / "checkpoint.pt", weights_only=False)["objects"]["loss"]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)  # policy, value, its target, model


def test_a_nan_reward_is_refused_at_the_buffer_and_the_weights_stay_finite(run_recipe, tmp_path, monkeypatch,
                                                                          nan_reward_at):
    nan_reward_at(monkeypatch, "svg", 250)
    result = run_recipe("svg", "env=Pendulum", "logger=csv", *TINY, "total_steps=600")
    assert result.status == "finished" and result.env_steps == 600
    rejected = (tmp_path / "svg" / "logs" / "scalars" / "data" / "rejected_transitions.csv").read_text().splitlines()
    assert [line.split(",") for line in rejected] == [["step", "value"], ["200", "0.0"], ["400", "1.0"], ["600", "0.0"]]
    objects = torch.load(tmp_path / "svg" / "checkpoint.pt", weights_only=False)["objects"]
    for name in ("actor", "loss", "optim_actor", "optim_value", "optim_model"):
        assert nonfinite_tensors(objects[name]) == [], name  # policy, value, its target, model, Adam's moments
    stored = objects["buffer"]["_storage"]["_storage"]
    assert len(stored["observation"]) == 599 and torch.isfinite(stored["next.reward"]).all()


def test_svg_learns_pendulum(run_recipe, one_thread):
    """The paper's SVG scores 141.4 +- 62.4 at 200k steps. Pendulum's reward is largest hanging still (theta = 0
    is upright), so single episodes of an untrained policy can score 170 from a low start: the test averages
    the ten episodes of steps 2000-4000, which follow the first block of updates (after step 2000). Calibrated on seeds 0-2: 160, 147 and 182;
    the same run with the policy frozen (``lr=1e-9``, seed 0): -41."""
    result = run_recipe("svg", "env=Pendulum", "logger=none", "total_steps=4000")
    returns = result.episode_returns
    assert len(returns) == 20 and np.mean(returns[10:]) >= 100, returns
