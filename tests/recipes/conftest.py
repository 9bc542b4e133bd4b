"""Run a recipe's ``train(cfg)`` in-process, its config composed by Hydra as on the command line."""
from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir
from torchrl.envs import Transform, TransformedEnv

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




class NaNRewardAt(Transform):
    """The reward of the ``step``-th env step (1-based) is NaN, once: a simulator fault in the real data."""

    def __init__(self, step: int):
        super().__init__()
        self.step, self.steps = step, 0

    def _step(self, tensordict, next_tensordict):
        self.steps += 1
        if self.steps == self.step:
            next_tensordict.set("reward", torch.full_like(next_tensordict.get("reward"), float("nan")))
        return next_tensordict


@pytest.fixture
def nan_reward_at():
    """``nan_reward_at(monkeypatch, algo, step)``: the first env ``algo``'s recipe builds (its training env) returns
    a NaN reward at env step ``step``, once."""

    def patch(monkeypatch, algo: str, step: int) -> None:
        module, made = load_recipe(algo), []
        make_env = module.make_env

        def training_env_with_a_nan_reward(*args, **kwargs):
            env = make_env(*args, **kwargs)
            made.append(env)
            return TransformedEnv(env, NaNRewardAt(step)) if len(made) == 1 else env

        monkeypatch.setattr(module, "make_env", training_env_with_a_nan_reward)

    return patch
