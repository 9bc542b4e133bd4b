"""A run's random streams do not depend on its model: the arms of a sweep over model sizes see the same
random-phase data (the global RNG is the run's acting stream from the end of its setup on), whether the random phase
is counted in steps (PETS) or in paths (ME-TRPO)."""
from __future__ import annotations

import pytest
import torch

TINY = ["env=Pendulum", "logger=none", "total_steps=400", "init_random_steps=200", "frames_per_batch=200", "population=16", "num_elites=2",
        "cem_iterations=1", "horizon=3", "model_epochs=1", "weight_decay=0"]


@pytest.mark.parametrize("algo", ["pets_cem", "me_trpo"])
def test_two_model_sizes_see_the_same_random_phase(run_recipe, tmp_path, algo):
    if algo == "pets_cem":
        overrides = TINY
    else:  # the Dyna recipes' random phase: init_random_steps too
        overrides = ["env=Pendulum", "logger=none", "total_steps=400", "random_paths=1", "num_members=1",
                     "model_epochs=1", "policy_hidden_sizes=[8]"]
    rows = []
    for name, hidden in (("small", "[8]"), ("large", "[64,64]")):
        result = run_recipe(algo, *overrides, f"hidden_sizes={hidden}", run_dir=tmp_path / name)
        buffer = torch.load(tmp_path / name / "checkpoint.pt", weights_only=False)["objects"]["buffer"]
        # the random phase: the first episode (200 steps), the first 200 rows stored
        rows.append((result.episode_returns[0], buffer["_storage"]["_storage"]["action"][:200]))
    assert rows[0][0] == rows[1][0]
    torch.testing.assert_close(rows[0][1], rows[1][1], rtol=0, atol=0)
