"""``benchmarks/recipe_wallclock.py``: every recipe has a schedule its short budget gets through, the full run's
model fits follow the recipe's own, and a short run projected onto itself gives back its own seconds per phase."""
from __future__ import annotations

import importlib
import sys
from pathlib import Path

import pytest

from torchrl_mbrl.bench.config import find_recipes
from torchrl_mbrl.record.timing import PHASES

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"
RECIPES = find_recipes(Path(__file__).resolve().parents[2] / "recipes")


@pytest.fixture(scope="module")
def wallclock():
    sys.path.insert(0, str(BENCHMARKS))  # the benchmarks import their shared helpers as top-level modules
    try:
        yield importlib.import_module("recipe_wallclock")
    finally:
        sys.path.remove(str(BENCHMARKS))


@pytest.mark.parametrize("env", ["Pendulum", "HalfCheetah"])
def test_every_recipe_has_a_schedule_its_budget_gets_through(wallclock, env):
    for algo, recipe in RECIPES.items():
        plan = recipe.plan(recipe.settings([f"env={env}", "total_steps=200000"]), 200_000)
        starts, ends = zip(*plan.batches)
        assert starts[0] == 0 and ends[-1] == 200_000 and starts[1:] == ends[:-1], algo
        assert plan.budget > max(plan.fixed_until, plan.acting_from, plan.rounds_from), f"{algo}: all warm-up"
        short = [(start, min(end, plan.budget)) for start, end in plan.batches if start < plan.budget]
        rounds = [end for _, end in short if end > max(plan.fixed_until, plan.rounds_from)]
        assert len(rounds) > plan.skips_last_round, f"{algo}: the budget holds no round of updates"
        if plan.model_fit != "per_round":  # fits that grow with the data, until the buffer is full
            rows = [r for r, _ in plan.fit_rows]
            assert 0 < rows[0] < max(rows), algo


def test_the_full_runs_fits_follow_the_recipes_storage(wallclock):
    def plan(algo, env):
        return RECIPES[algo].plan(RECIPES[algo].settings([f"env={env}", "total_steps=200000"]), 200_000)

    pets = plan("pets_cem", "Pendulum")  # 1000 random steps, then the first episode (200) of each 1000-step batch
    assert len(pets.fit_rows) == 200 and pets.fit_rows[:2] == [(1000, None), (1200, None)] and pets.fit_rows[-1] == (40_800, None)
    rs = plan("rs", "HalfCheetah")  # the newest batch apart; a 100k buffer; 197k steps after the random ones: a last batch of 2000
    assert rs.fit_rows[:2] == [(3000, 3000), (6000, 3000)] and rs.fit_rows[-1] == (102_000, 2000)
    me_trpo = plan("me_trpo", "Pendulum")  # 25 paths of 200 per batch; no fit after the last batch
    assert len(me_trpo.fit_rows) == len(me_trpo.batches) - 1 == 39 and me_trpo.fit_rows[-1] == (195_000, None)
    assert plan("mb_mf", "Pendulum").fixed_until == 8000 + 3 * 1800  # MPC to 8000, DAgger in whole episodes
    assert plan("gps", "HalfCheetah").fixed_until == 20_000  # 4 iterations of 5 episodes fill the window of 20


TINY = {  # (total steps, settings): small models and planners, no intermediate checkpoints
    "sac": (600, ["init_random_steps=200", "warmup_steps=200", "frames_per_batch=200", "batch_size=32", "utd_ratio=0.25",
                  "eval_every=200", "eval_steps=200"]),
    "ppo": (400, ["frames_per_batch=200", "epochs=2", "value_epochs=3"]),
    "rs": (600, ["init_random_steps=200", "frames_per_batch=200", "population=32", "horizon=5", "hidden_sizes=[32,32]",
                 "model_epochs=2"]),
    "pets_cem": (1000, ["init_random_steps=200", "frames_per_batch=400", "population=32", "num_elites=4",
                        "cem_iterations=2", "horizon=5", "hidden_sizes=[32,32]", "model_epochs=2", "weight_decay=0"]),
    "me_trpo": (600, ["random_paths=1", "onpolicy_paths=1", "num_members=2", "hidden_sizes=[16]", "model_epochs=5",
                      "imagined_steps=400", "trpo_iterations=2", "policy_hidden_sizes=[8]"]),
    "mb_mf": (1000, ["model_hidden_sizes=[32,32]", "population=50", "horizon=5", "bc_epochs=5", "bc_batch_size=100",
                     "init_random_steps=200", "model_based_steps=600", "model_batch_steps=200", "dagger_iterations=1",
                     "dagger_steps=150", "frames_per_batch=200", "relabel_chunk=50", "eval_episodes=1",
                     "model_epochs=2"]),
}


@pytest.mark.parametrize("algo", sorted(TINY))
def test_a_short_run_projected_onto_itself_gives_back_its_seconds(wallclock, tmp_path, one_thread, algo):
    total, settings = TINY[algo]
    settings = ["logger=none", "checkpoint_every=0", *settings]
    m = wallclock.measure(RECIPES[algo], algo, "Pendulum", total, tmp_path / "run", extra=tuple(settings))
    assert m.error is None and m.results.env_steps == total
    cfg = RECIPES[algo].settings(["env=Pendulum", f"total_steps={total}", *settings])
    plan = RECIPES[algo].plan(cfg, total)
    projected = wallclock.project(plan, m, total).seconds
    measured = dict.fromkeys(wallclock.COLUMNS, 0.0)
    for phase, seconds in m.results.phase_seconds.items():
        measured[phase if phase in PHASES else "other"] += seconds
    measured["rest"] = m.results.wall_clock_s - sum(m.results.phase_seconds.values())
    assert projected == pytest.approx(measured, rel=1e-6, abs=1e-9)
    if plan.model_fit == "per_minibatch_step":  # the schedule's fits are the run's, step for step
        assert wallclock.minibatch_steps(plan.fit_rows, m.fitter, m.fitter["epochs"]) == sum(f.work for f in m.fits)
        assert [(f.rows, f.newest) for f in m.fits] == plan.fit_rows
