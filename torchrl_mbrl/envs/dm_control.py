"""dm_control tasks as flat-observation TorchRL envs, ready for the library's planners and world models."""
from __future__ import annotations

import difflib
import functools

import torch
from torchrl.envs import CatTensors, Compose, DMControlEnv, DoubleToFloat, EnvBase, TransformedEnv

__all__ = ["ResumableDMControlEnv", "dm_control_env", "dm_control_step_limit", "parse_dm_control_name"]


class ResumableDMControlEnv(DMControlEnv):
    """TorchRL's ``DMControlEnv`` whose task RNG (the initial-state distribution) travels with
    ``state_dict()``, so a checkpointed run resets to the same states on resume.

    Saved right after a reset (no step since), the state is the RNG as it was before that reset: loading it
    and resetting reproduces the episode that was about to start (a collector has already reset its env at
    a batch end that closes an episode).
    """

    def _reset(self, tensordict=None, **kwargs):
        self._random_before_reset = self._env.task.random.get_state()
        self._steps_since_reset = 0
        return super()._reset(tensordict, **kwargs)

    def _step(self, tensordict):
        self._steps_since_reset = getattr(self, "_steps_since_reset", 0) + 1
        return super()._step(tensordict)

    def get_extra_state(self) -> dict:
        at_episode_start = getattr(self, "_steps_since_reset", None) == 0
        return {"random": self._random_before_reset if at_episode_start else self._env.task.random.get_state()}

    def set_extra_state(self, state: dict) -> None:
        self._env.task.random.set_state(state["random"])


def _suite():
    from torchrl_mbrl.extras import require

    return require("dm_control.suite", "dmc", what="dmc:<domain>-<task> envs")


def parse_dm_control_name(name: str) -> tuple[str, str]:
    """``"cartpole-swingup"`` (or ``"dmc:cartpole-swingup"``, ``"dmc/cartpole-swingup"``) -> ``("cartpole", "swingup")``.

    Raises:
        ValueError: not ``domain-task`` or not a dm_control suite task (naming the close matches and the valid ones).
        ImportError: dm_control is not installed (naming the ``dmc`` extra).
    """
    suite = _suite()
    body = name.removeprefix("dmc:").removeprefix("dmc/")
    domain, _, task = body.partition("-")
    if (domain, task) not in suite.ALL_TASKS:
        valid = [f"{d}-{t}" for d, t in suite.ALL_TASKS]
        close = difflib.get_close_matches(body, valid, n=3)
        hint = f" (did you mean {', '.join('dmc:' + c for c in close)}?)" if close else ""
        raise ValueError(f"unknown dm_control task {name!r}{hint}; valid (as dmc:<domain>-<task>): {', '.join(valid)}")
    return domain, task


@functools.cache
def dm_control_step_limit(domain: str, task: str) -> int | None:
    """Control steps per episode of a dm_control task (its time limit over its control timestep); ``None`` for a
    task without a time limit. Loads the task once (no rendering).

    Examples:
        >>> dm_control_step_limit("cartpole", "swingup")
        1000
    """
    env = _suite().load(domain, task)
    try:
        limit = env._step_limit  # dm_control's Environment: time_limit / control_timestep, inf when unlimited
    finally:
        env.close()
    return None if limit == float("inf") else round(limit)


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
    episode of 1000 control steps has ``1000 / action_repeat`` transitions. The task's RNG is part of the
    env's state (:class:`ResumableDMControlEnv`), so ``env_state_dict`` checkpoints it.

    Examples:
        >>> env = dm_control_env("cartpole-swingup", action_repeat=8, seed=0)
        >>> env.rollout(3)["next", "observation"].shape
        torch.Size([3, 5])
    """
    domain, task = parse_dm_control_name(name)
    if not isinstance(action_repeat, int) or action_repeat < 1:
        raise ValueError(f"action_repeat must be a positive integer, got {action_repeat!r}")
    base = ResumableDMControlEnv(domain, task, frame_skip=action_repeat, device=device)
    keys = list(base.observation_spec.keys())
    env = TransformedEnv(base, Compose(DoubleToFloat(), CatTensors(in_keys=keys, out_key="observation")))
    if seed is not None:
        env.set_seed(seed)
    return env
