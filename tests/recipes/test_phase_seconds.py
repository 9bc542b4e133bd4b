"""Every recipe splits its wall-clock time by phase (``results.phase_seconds``), and the split survives a resume."""
from __future__ import annotations

import pytest
import torch

from torchrl_mbrl.record import RunResults

# tiny settings (those of the recipes' own smoke tests) and the phases each recipe's loop goes through
SMALL_PLANNER = ["population=32", "horizon=5", "hidden_sizes=[32,32]", "model_epochs=2"]
RECIPES = {
    "sac": (["total_steps=400", "init_random_steps=200", "warmup_steps=200", "frames_per_batch=200", "batch_size=32",
             "utd_ratio=0.25", "eval_every=200", "eval_steps=200"], {"acting", "policy_update", "evaluation"}),
    "td3": (["total_steps=400", "init_random_steps=200", "warmup_steps=200", "frames_per_batch=200", "batch_size=32",
             "utd_ratio=0.25", "eval_every=200", "eval_steps=200"], {"acting", "policy_update", "evaluation"}),
    "ppo": (["total_steps=400", "frames_per_batch=200", "epochs=2", "value_epochs=3"], {"acting", "policy_update"}),
    "trpo": (["total_steps=400", "frames_per_batch=200", "value_epochs=1"], {"acting", "policy_update"}),
    "rs": (["total_steps=400", "init_random_steps=200", "frames_per_batch=200", *SMALL_PLANNER],
           {"acting", "model_fit"}),
    "pets_cem": (["total_steps=400", "init_random_steps=200", *SMALL_PLANNER, "num_elites=4", "cem_iterations=2",
                  "weight_decay=0"], {"acting", "model_fit"}),
    "gt_rs": (["total_steps=200", "frames_per_batch=100", "population=32", "horizon=5"], {"acting"}),
    "me_trpo": (["total_steps=600", "random_paths=1", "onpolicy_paths=1", "num_members=2", "hidden_sizes=[16]",
                 "model_epochs=5", "imagined_steps=400", "trpo_iterations=2", "policy_hidden_sizes=[8]"],
                {"acting", "model_fit", "policy_update"}),
    "slbo": (["total_steps=400", "stage_steps=200", "hidden_sizes=[16]", "inner_rounds=2", "model_steps=3",
              "trpo_updates=2", "imagined_steps=200", "eval_steps=200", "value_epochs=1", "policy_hidden_sizes=[8]"],
             {"acting", "model_fit", "policy_update", "evaluation"}),
    "mb_mpo": (["total_steps=600", "init_random_steps=200", "tasks=2", "num_members=2", "hidden_sizes=[16]",
                "model_epochs=3", "rollouts_per_task=2", "maml_steps=2", "imagined_horizon=20",
                "policy_hidden_sizes=[8]"], {"acting", "model_fit", "policy_update"}),
    "mb_mf": (["model_hidden_sizes=[32,32]", "population=50", "horizon=5", "bc_epochs=5", "bc_batch_size=100",
               "init_random_steps=200", "model_based_steps=600", "model_batch_steps=200", "dagger_iterations=1",
               "dagger_steps=150", "frames_per_batch=200", "relabel_chunk=50", "eval_episodes=1", "model_epochs=2",
               "total_steps=1000"], {"acting", "model_fit", "policy_update", "evaluation", "relabelling"}),
    "ilqg": (["model=ensemble", "horizon=5", "iterations=2", "num_trajectories=3", "frames_per_batch=50",
              "checkpoint_every=50", "total_steps=200", "init_random_steps=150", "num_members=2", "hidden_sizes=[16,16]",
              "weight_decay=0", "model_epochs=1"], {"acting", "model_fit"}),
    "gps": (["steps_per_iteration=400", "policy_iterations=20", "total_steps=800"],
            {"acting", "model_fit", "policy_update", "evaluation"}),
    "pilco": (["total_steps=400", "num_inducing=20", "model_iterations=20", "num_basis=5", "planning_horizon=10",
               "policy_iterations=3", "initial_state_samples=50"], {"acting", "model_fit", "policy_update"}),
    "svg": (["total_steps=400", "warmup_steps=200", "frames_per_batch=200", "batch_size=32", "utd_ratio=0.25"],
            {"acting", "model_fit", "policy_update"}),
}


@pytest.mark.parametrize("algo", sorted(RECIPES))
def test_every_recipe_times_its_phases(run_recipe, tmp_path, one_thread, algo):
    overrides, phases = RECIPES[algo]
    run_recipe(algo, "env=Pendulum", "logger=none", *overrides)
    saved = RunResults.load(tmp_path / algo / "results.json")
    assert saved.status == "finished"
    assert set(saved.phase_seconds) == phases and all(s > 0 for s in saved.phase_seconds.values())
    assert sum(saved.phase_seconds.values()) <= saved.wall_clock_s  # each second counted once
    # acting is the collector's time: the policy's (or planner's) own calls are part of it
    assert saved.phase_seconds["acting"] >= saved.metrics["action_selection_total_s"]


def test_phase_seconds_survive_a_resume(run_recipe, tmp_path, monkeypatch, die_after):
    common = ["env=Pendulum", "logger=none", "checkpoint_every=400", *RECIPES["sac"][0][1:], "total_steps=800"]
    with monkeypatch.context() as patch:
        die_after(patch, 600)  # after the checkpoint at 400: steps 400-600 are lost and redone
        with pytest.raises(KeyboardInterrupt):
            run_recipe("sac", *common, run_dir=tmp_path / "killed")
    killed = RunResults.load(tmp_path / "killed" / "results.json")
    assert killed.status == "interrupted" and killed.phase_seconds["acting"] > 0  # recorded up to the kill
    first_part = torch.load(tmp_path / "killed" / "checkpoint.pt", weights_only=False)["phase_seconds"]
    assert set(first_part) == {"acting", "policy_update", "evaluation"}
    resumed = run_recipe("sac", *common, "resume=true", run_dir=tmp_path / "killed")
    assert resumed.status == "finished" and set(resumed.phase_seconds) == set(first_part)
    assert all(resumed.phase_seconds[p] > first_part[p] for p in first_part)  # the first part's totals, then more
    assert sum(resumed.phase_seconds.values()) <= resumed.wall_clock_s
