"""Run a recipe's ``train(cfg)`` in-process, its config composed by Hydra as on the command line."""
from __future__ import annotations

import importlib.util
import inspect
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

RECIPES = Path(__file__).resolve().parents[2] / "recipes"


def load_recipe(algo: str):
    spec = importlib.util.spec_from_file_location(f"recipe_{algo}", RECIPES / algo / f"{algo}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def compose_config(algo: str, overrides: list[str]):
    with initialize_config_dir(config_dir=str(RECIPES / algo), version_base=None):
        return compose(config_name="config", overrides=overrides)


@pytest.fixture
def run_recipe(tmp_path):
    def run(algo: str, *overrides: str, run_dir: Path | None = None):
        overrides = [f"run_dir={run_dir or tmp_path / algo}", "progress=false", *overrides]
        train = load_recipe(algo).train
        if "cli_overrides" in inspect.signature(train).parameters:  # shooting recipes: the CLI beats env_overrides
            return train(compose_config(algo, overrides), cli_overrides=overrides)
        return train(compose_config(algo, overrides))

    return run


@pytest.fixture
def recipe_config():
    return compose_config
