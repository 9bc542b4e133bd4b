"""Typed recipe settings: types, ranges, choices and relations, every bad key named at once."""
from __future__ import annotations

from dataclasses import dataclass

import pytest
from omegaconf import OmegaConf

from torchrl_mbrl.recipe import ConfigError, RunSettings, check_config, describe_devices, setting


@dataclass
class Toy(RunSettings):
    hidden_sizes: list[int] = setting(ge=1)
    gamma: float = setting(ge=0, le=1)
    optimizer: str = setting(choices=("adam", "sgd"))
    weight_decay: float | list[float] = setting(ge=0)
    warmup: int = setting(ge=0, required=False)

    def relations(self):
        if self.optimizer == "sgd" and self.warmup:
            yield f"warmup={self.warmup}: sgd takes no warm-up"


GOOD = dict(env="Pendulum", seed=0, total_steps=1000, obs_noise=0.0, action_noise=0.1, device="cpu", run_dir="runs/x",
            logger="csv", wandb_project="p", wandb_group=None, wandb_mode="offline", resume=False, checkpoint_every=0,
            progress=True, hidden_sizes=[8, 8], gamma=0.99, optimizer="adam", weight_decay=[0.1, 0.2])


def test_a_valid_config_becomes_the_typed_settings():
    cfg = OmegaConf.create({**GOOD, "total_steps": 2e5, "gamma": 1, "run_dir": "runs/${env}"})
    settings = check_config(cfg, Toy, name="toy")
    assert isinstance(settings, Toy) and settings.total_steps == 200_000 and isinstance(settings.total_steps, int)
    assert settings.gamma == 1.0 and isinstance(settings.gamma, float) and settings.run_dir == "runs/Pendulum"
    assert settings.warmup is None and settings.to_dict()["hidden_sizes"] == [8, 8]
    assert check_config(settings, Toy, name="toy") is settings


def test_every_bad_key_is_named_with_its_value_and_what_is_valid():
    bad = {**GOOD, "total_steps": 1.5, "seed": "abc", "gamma": 2.0, "optimizer": "newton", "resume": 1,
           "hidden_sizes": [8, 0], "obs_noise": float("nan"), "device": "gpu", "logger": "tensorboard", "extra": 3}
    del bad["wandb_mode"]
    with pytest.raises(ConfigError) as caught:
        check_config(bad, Toy, name="toy")
    assert caught.value.problems == [
        "extra: not a setting of toy; valid: " + ", ".join(k for k in GOOD if k != "weight_decay") + ", weight_decay, warmup",
        "seed='abc': expected an integer >= 0",
        "total_steps=1.5: expected an integer >= 1",
        "obs_noise=nan: expected a number >= 0",
        f"device='gpu': expected {describe_devices()}",
        "logger='tensorboard': expected one of csv, wandb, none",
        "wandb_mode: missing",
        "resume=1: expected true or false",
        "hidden_sizes=[8, 0]: expected a list of integers >= 1",
        "gamma=2.0: expected a number in [0, 1]",
        "optimizer='newton': expected one of adam, sgd",
    ]
    assert str(caught.value).startswith("invalid settings for toy (extra, seed, total_steps, obs_noise, device, logger,")
    assert isinstance(caught.value, ValueError)


def test_relations_are_checked_once_the_keys_are_valid():
    with pytest.raises(ConfigError, match="warmup=5: sgd takes no warm-up"):
        check_config({**GOOD, "optimizer": "sgd", "warmup": 5}, Toy, name="toy")
    with pytest.raises(ConfigError, match=r"weight_decay=\[-1.0\]: expected a number >= 0 or a list of numbers >= 0"):
        check_config({**GOOD, "weight_decay": [-1.0]}, Toy, name="toy")
