"""The recipe kit's own pieces: keys required where other settings use them, settings handed to constructors
(:func:`options`), and one entry point per recipe (:func:`recipe_main`)."""
from __future__ import annotations

import math
import subprocess
import sys
from dataclasses import dataclass

import pytest

from torchrl_mbrl.objectives import TRPOLoss
from torchrl_mbrl.recipe import ConfigError, DynaSettings, RunSettings, check_config, options, setting

BASE = {"env": "Pendulum", "seed": 0, "total_steps": 10, "obs_noise": 0.0, "action_noise": 0.0, "device": "cpu",
        "run_dir": "r", "logger": "none", "wandb_project": "p", "wandb_group": None, "wandb_mode": "offline",
        "resume": False, "checkpoint_every": 0, "progress": False}


def _uses_cem(cfg) -> str | None:
    """optimizer=cem"""
    return "optimizer=cem plans with it" if cfg.optimizer == "cem" else None


@dataclass
class PlannerSettings(RunSettings):
    optimizer: str = setting(choices=("cem", "random"))
    population: int = setting(ge=1)
    num_elites: int = setting(ge=1, required=_uses_cem)

    def relations(self):
        if self.optimizer == "cem" and self.num_elites > self.population:
            yield f"num_elites={self.num_elites}: at most population={self.population}"


def test_a_key_is_required_only_where_the_settings_use_it():
    assert check_config({**BASE, "optimizer": "random", "population": 8}, PlannerSettings, name="p").num_elites is None
    # given anyway, it is checked like any key (and the optimizer ignores it)
    assert check_config({**BASE, "optimizer": "random", "population": 8, "num_elites": 2}, PlannerSettings,
                        name="p").num_elites == 2
    with pytest.raises(ConfigError) as caught:
        check_config({**BASE, "optimizer": "random", "population": 8, "num_elites": 0}, PlannerSettings, name="p")
    assert caught.value.problems == ["num_elites=0: expected an integer >= 1"]
    with pytest.raises(ConfigError) as caught:  # missing where needed; the relations wait for every key
        check_config({**BASE, "optimizer": "cem", "population": 8}, PlannerSettings, name="p")
    assert caught.value.problems == ["num_elites: missing (optimizer=cem plans with it)"]



def test_a_key_the_settings_do_not_use_is_not_recorded():
    """A run records what it used: random shooting's settings leave CEM's keys out of the record, so adding them
    to the schema changes no earlier run's record."""
    unused = check_config({**BASE, "optimizer": "random", "population": 8}, PlannerSettings, name="p")
    assert "num_elites" not in unused.to_dict() and unused.to_dict()["population"] == 8
    given = check_config({**BASE, "optimizer": "random", "population": 8, "num_elites": 2}, PlannerSettings, name="p")
    assert given.to_dict()["num_elites"] == 2
    cem = check_config({**BASE, "optimizer": "cem", "population": 8, "num_elites": 2}, PlannerSettings, name="p")
    assert cem.to_dict()["num_elites"] == 2

class Step:
    def __init__(self, network, *, max_kl: float = 0.01, damping: float = 0.1, kl_tolerance: float = 1.0):
        self.max_kl, self.damping, self.kl_tolerance = max_kl, damping, kl_tolerance


@dataclass
class StepSettings(RunSettings):
    max_kl: float = setting(gt=0)
    damping: float = setting(ge=0)
    kl_tolerance: float | None = setting(ge=1, option=lambda v: math.inf if v is None else v)
    hidden: int = setting(ge=1)  # not a keyword of Step


def test_options_hands_a_constructor_the_keys_its_signature_names():
    cfg = check_config({**BASE, "max_kl": 0.05, "damping": 0.2, "kl_tolerance": None, "hidden": 4}, StepSettings,
                       name="s")
    assert options(cfg, Step) == {"max_kl": 0.05, "damping": 0.2, "kl_tolerance": math.inf}
    assert options(cfg, Step, damping=0.0) == {"max_kl": 0.05, "damping": 0.0, "kl_tolerance": math.inf}
    assert Step(None, **options(cfg, Step)).kl_tolerance == math.inf


def test_the_dyna_keys_reach_trpo_loss_with_no_kl_check_as_inf():
    dyna = {"policy_hidden_sizes": [8], "policy_activation": "tanh", "init_log_std": 0.0, "gamma": 0.99,
            "gae_lambda": 0.95, "max_kl": 0.01, "damping": 0.1, "cg_iters": 10, "max_backtracks": 10,
            "kl_tolerance": None, "compile_imagination": False}
    cfg = check_config({**BASE, **dyna}, DynaSettings, name="dyna")
    assert options(cfg, TRPOLoss) == {"max_kl": 0.01, "damping": 0.1, "cg_iters": 10, "max_backtracks": 10,
                                      "kl_tolerance": math.inf}


RECIPE = """
from dataclasses import dataclass
import torchrl_mbrl.suite  # the suite's env names (Acrobot)
from torchrl_mbrl.recipe import RunSettings, recipe_main, setting

@dataclass
class TinySettings(RunSettings):
    horizon: int = setting(ge=1)

def train(cfg):
    print("trained", cfg.env, cfg.horizon)

configure, main = recipe_main(train, TinySettings, __file__)

if __name__ == "__main__":
    main()
"""


def tiny_recipe(folder):
    folder.mkdir()
    (folder / "tiny.py").write_text(RECIPE)
    (folder / "config.yaml").write_text("\n".join(f"{k}: {'null' if v is None else v}" for k, v in BASE.items())
                                        + "\nhorizon: 5   # planning depth\nhydra:\n  output_subdir: null\n")
    (folder / "env_overrides.yaml").write_text("Acrobot: {horizon: 9}\n")
    return folder / "tiny.py"


def test_recipe_main_gives_configure_with_the_env_overrides_and_a_hydra_main(tmp_path):
    script = tiny_recipe(tmp_path / "tiny")

    def run(*args):
        return subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, timeout=300,
                              cwd=tmp_path)

    done = run("env=Acrobot", f"run_dir={tmp_path}/r")
    assert done.returncode == 0 and "trained Acrobot 9" in done.stdout, done.stderr  # the env's override
    done = run("env=Acrobot", "horizon=3", f"run_dir={tmp_path}/r")
    assert "trained Acrobot 3" in done.stdout, done.stderr  # the command line beats it
    done = run("horizon=0", f"run_dir={tmp_path}/r")
    assert done.returncode == 2 and done.stderr.strip().splitlines() == [
        "error: invalid settings for tiny (horizon):", "  horizon=0: expected an integer >= 1"]
    done = run("--help")
    assert done.returncode == 0 and "trained" not in done.stdout
    lines = done.stdout.splitlines()
    assert lines[lines.index("  horizon = 5") + 1] == "      an integer >= 1. planning depth"
