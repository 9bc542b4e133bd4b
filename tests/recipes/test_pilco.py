"""The PILCO recipe: a smoke run with its logs, exact resume, and learning on MountainCar."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from torchrl_mbrl.record import Run, RunResults

TINY = ["num_inducing=20", "model_iterations=20", "num_basis=5", "planning_horizon=10", "policy_iterations=3",
        "initial_state_samples=50"]


def test_smoke(run_recipe, tmp_path):
    result = run_recipe("pilco", "env=MountainCar", "logger=csv", "total_steps=400", *TINY)
    assert result.status == "finished" and result.env_steps == 400 and result.episode_steps == [200, 400]
    saved = RunResults.load(tmp_path / "pilco" / "results.json")
    assert saved.algorithm == "pilco" and saved.metrics["action_selections"] == 400
    scalars = tmp_path / "pilco" / "logs" / "scalars"
    for name in ("pilco/expected_return", "pilco/noise", "pilco/policy_evaluations", "time/model_fit_s", "time/policy_search_s"):
        rows = (scalars / f"{name}.csv").read_text().splitlines()
        assert [row.split(",")[0] for row in rows] == ["step", "200", "400"], name  # one model fit and search per episode


def test_a_terminating_env_runs(run_recipe):
    result = run_recipe("pilco", "env=Hopper-ET", "logger=none", "total_steps=200", *TINY)
    assert result.status == "finished" and result.env_steps == 200


def test_resume_continues_exactly(run_recipe, tmp_path, monkeypatch, die_after):
    common = ["env=MountainCar", "logger=csv", "checkpoint_every=200", "total_steps=600", *TINY]
    straight = run_recipe("pilco", *common, run_dir=tmp_path / "straight")
    with monkeypatch.context() as patch:
        die_after(patch, 400)  # after the checkpoint at 200: the second episode and its update are redone
        with pytest.raises(KeyboardInterrupt):
            run_recipe("pilco", *common, run_dir=tmp_path / "killed")
    resumed = run_recipe("pilco", *common, "resume=true", run_dir=tmp_path / "killed")
    assert resumed.episode_returns == straight.episode_returns
    a = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=False)["objects"]
    b = torch.load(tmp_path / "killed" / "checkpoint.pt", weights_only=False)["objects"]
    for name in ("controller", "model"):
        assert all(torch.equal(a[name][k], b[name][k]) for k in a[name]), name


def test_a_non_finite_transition_is_left_out_of_the_model_and_counted(run_recipe, tmp_path, monkeypatch):
    # the collector hands over one transition whose next observation is NaN (the env itself goes on): reliability
    # probe 33's fault, inside the run
    original = Run.collect

    def collect(self, collector, *args, **kwargs):
        for batch in original(self, collector, *args, **kwargs):
            if self.env_steps == 0:
                batch["next", "observation"][57, 0] = float("nan")
            yield batch

    monkeypatch.setattr(Run, "collect", collect)
    result = run_recipe("pilco", "env=MountainCar", "logger=csv", "total_steps=400", *TINY)
    assert result.status == "finished"
    rows = (tmp_path / "pilco" / "logs" / "scalars" / "data" / "rejected_transitions.csv").read_text().split()
    assert [row.split(",")[:2] for row in rows] == [["step", "value"], ["200", "1.0"], ["400", "0.0"]]
    model = torch.load(tmp_path / "pilco" / "checkpoint.pt", weights_only=False)["objects"]["model"]
    assert all(bool(torch.isfinite(v).all()) for v in model.values() if v.is_floating_point())


def test_a_kernel_matrix_that_needs_its_jitter_names_it(run_recipe):
    with pytest.raises(torch.linalg.LinAlgError, match=r"K\(Z, Z\).* jitter=0 is too small"):
        run_recipe("pilco", "env=MountainCar", "seed=3", "logger=none", "total_steps=400", "jitter=0", *TINY)


def test_pilco_learns_mountain_car(run_recipe, one_thread):
    """The paper's PILCO scores -59.0 on MountainCar (a uniform random policy about -105). The first episode is the
    initial random controller's, whose return depends on the seed; the fourth episode (800 steps, at the recipe's
    defaults) must reach -75. Calibrated on seeds 0-2: [-93.8, -152.7, -60.0, -58.8], [-60.1, -146.9, -172.0,
    -59.3] and [-65.3, -131.0, -69.2, -70.7] (about 3 minutes each on one core); the test runs seed 0, whose
    initial controller scores -94."""
    result = run_recipe("pilco", "env=MountainCar", "seed=0", "logger=none", "total_steps=800")
    returns = result.episode_returns
    assert len(returns) == 4 and returns[-1] >= -75, returns
