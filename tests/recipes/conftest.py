"""Run a recipe's ``train(cfg)`` in-process, its config composed by Hydra as on the command line."""
from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from torchrl_mbrl.bench.config import find_recipes
from torchrl_mbrl.record import Run

RECIPES = find_recipes(Path(__file__).resolve().parents[2] / "recipes")


def load_recipe(algo: str):
    return RECIPES[algo].module()


def compose_config(algo: str, overrides: list[str]):
    """The settings the recipe's command line would build: Hydra's composition, then the recipe's own
    ``configure`` (per-env defaults the command line beats, validation)."""
    recipe = RECIPES[algo]
    with initialize_config_dir(config_dir=str(recipe.config.parent), version_base=None):
        cfg = compose(config_name=recipe.config.stem, overrides=overrides)
    return recipe.module().configure(cfg, overrides)


@pytest.fixture
def run_recipe(tmp_path):
    def run(algo: str, *overrides: str, run_dir: Path | None = None):
        overrides = [f"run_dir={run_dir or tmp_path / algo}", "progress=false", *overrides]
        return load_recipe(algo).train(compose_config(algo, overrides))

    return run


@pytest.fixture
def recipe_config():
    return compose_config


@pytest.fixture
def die_after():
    """``die_after(monkeypatch, steps)``: the run crashes (as if killed) once it has recorded ``steps`` env steps."""

    def patch(monkeypatch, steps: int):
        original = Run.record

        def record(self, batch):
            out = original(self, batch)
            if self.env_steps >= steps:
                raise KeyboardInterrupt("killed")
            return out

        monkeypatch.setattr(Run, "record", record)

    return patch


