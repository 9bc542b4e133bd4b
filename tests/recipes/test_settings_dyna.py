"""Settings of the Dyna recipes and SVG that cannot make sense are refused up front, one line each, instead of
failing after a stage or finishing without learning."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from torchrl_mbrl.recipe import ConfigError

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize(
    ("algo", "overrides", "problems"),
    [
        ("slbo", ["multi_step=500", "stage_steps=200"],
         ["multi_step=500: at most 199, as the first model fit has the 200 transitions of the first stage "
          "(stage_steps=200)"]),
        ("slbo", ["buffer_size=10", "stage_steps=200"],
         ["buffer_size=10: at least one stage of real data (stage_steps=200)"]),
        ("me_trpo", ["buffer_size=10", "random_paths=1", "onpolicy_paths=2"],
         ["buffer_size=10: at least one batch of real data (400 steps: 2 paths of 200)"]),
        ("me_trpo", ["random_paths=3", "total_steps=600"],
         ["random_paths=3: its 600 steps leave none of total_steps=600 to the policy"]),
        ("mb_mpo", ["buffer_size=10", "init_random_steps=200", "tasks=2", "num_members=2"],
         ["buffer_size=10: at least one batch of real data (400 steps: the larger of init_random_steps and tasks x "
          "the env's horizon)"]),
        ("mb_mpo", ["init_random_steps=5000", "total_steps=600"],
         ["init_random_steps=5000: below total_steps=600, or the run only acts at random"]),
        ("svg", ["total_steps=40", "warmup_steps=0", "frames_per_batch=40"],
         ["total_steps=40: less than one Pendulum episode (200 steps); no episode would be recorded"]),
    ],
)
def test_settings_that_cannot_make_sense_are_refused(recipe_config, algo, overrides, problems):
    with pytest.raises(ConfigError) as caught:
        recipe_config(algo, ["env=Pendulum", *overrides])
    assert caught.value.problems == problems


@pytest.mark.parametrize(
    ("algo", "overrides"),
    [
        ("slbo", ["env=Pendulum", "multi_step=199", "stage_steps=200", "buffer_size=200"]),
        ("me_trpo", ["env=Pendulum", "buffer_size=400", "random_paths=1", "onpolicy_paths=2", "total_steps=201"]),
        ("mb_mpo", ["env=Pendulum", "buffer_size=400", "init_random_steps=200", "tasks=2", "num_members=2",
                    "total_steps=201"]),
        ("svg", ["env=Pendulum", "total_steps=200", "warmup_steps=0", "frames_per_batch=200"]),
        ("svg", ["env=Hopper-ET", "total_steps=400", "warmup_steps=200", "frames_per_batch=200"]),  # episodes end early
    ],
)
def test_the_limits_themselves_are_accepted(recipe_config, algo, overrides):
    settings = recipe_config(algo, overrides)
    assert [f"{key}={getattr(settings, key)}" for key in (o.split("=")[0] for o in overrides)] == overrides


def test_slbo_multi_step_beyond_a_stage_exits_2_before_anything_runs(tmp_path):
    done = subprocess.run(
        [sys.executable, str(ROOT / "recipes" / "slbo" / "slbo.py"), "env=Pendulum", "stage_steps=200",
         "multi_step=500", f"run_dir={tmp_path}/r", "progress=false"],
        capture_output=True, text=True, timeout=300,
    )
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().splitlines() == [
        "error: invalid settings for slbo (multi_step):",
        "  multi_step=500: at most 199, as the first model fit has the 200 transitions of the first stage "
        "(stage_steps=200)",
    ]
    assert not (tmp_path / "r" / "results.json").exists()
