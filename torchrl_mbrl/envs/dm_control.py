"""dm_control tasks as flat-observation TorchRL envs, ready for the library's planners and world models."""
from __future__ import annotations

import torch
from torchrl.envs import CatTensors, Compose, DMControlEnv, DoubleToFloat, EnvBase, TransformedEnv

__all__ = ["dm_control_env", "parse_dm_control_name"]


def parse_dm_control_name(name: str) -> tuple[str, str]:
    """``"cartpole-swingup"`` (or ``"dmc/cartpole-swingup"``) -> ``("cartpole", "swingup")``.

    Raises:
        ValueError: not ``domain-task`` or not a dm_control suite task (naming the valid ones).
    """
    from dm_control import suite

    body = name.removeprefix("dmc/")
    domain, _, task = body.partition("-")
    if (domain, task) not in suite.ALL_TASKS:
        valid = ", ".join(f"{d}-{t}" for d, t in suite.ALL_TASKS)
        raise ValueError(f"unknown dm_control task {name!r}; valid (as dmc/<domain>-<task>): {valid}")
    return domain, task


def dm_control_env(
    name: str,
    *,
    action_repeat: int = 1,
    seed: int | None = None,
    device: torch.device | str = "cpu",
) -> EnvBase:
    """A dm_control task through TorchRL's ``DMControlEnv``, its observation entries concatenated into one
    float32 ``"observation"`` (in the task's order) and its action in float32.

    ``action_repeat`` holds each action for that many control steps and sums their rewards (TorchRL's
    ``frame_skip``), as PlaNet and the PETS-on-dm_control literature do (cartpole-swingup: 8), so an
    episode of 1000 control steps has ``1000 / action_repeat`` transitions.

    Examples:
        >>> env = dm_control_env("cartpole-swingup", action_repeat=8, seed=0)
        >>> env.rollout(3)["next", "observation"].shape
        torch.Size([3, 5])
    """
    domain, task = parse_dm_control_name(name)
    if not isinstance(action_repeat, int) or action_repeat < 1:
        raise ValueError(f"action_repeat must be a positive integer, got {action_repeat!r}")
    base = DMControlEnv(domain, task, frame_skip=action_repeat, device=device)
    keys = list(base.observation_spec.keys())
    env = TransformedEnv(base, Compose(DoubleToFloat(), CatTensors(in_keys=keys, out_key="observation")))
    if seed is not None:
        env.set_seed(seed)
    return env
