"""The paper's metrics on results files: final performance, seed statistics, learning curves, timing.

A non-finite episode return (NaN or inf from a faulty env step; ``null`` in a strict-JSON ``results.json``) is
never averaged in, and never dropped unseen: :func:`nonfinite_episodes` names each one, :func:`finite_episodes`
is the run without them (what its metric and curve are computed from), and :func:`mean_std` says which seeds
had no finite metric at all.
"""
from __future__ import annotations

import dataclasses
from typing import NamedTuple

import numpy as np

from torchrl_mbrl.record.results import (  # the metric is defined with the results
    RunResults,
    final_performance,
)
from torchrl_mbrl.suite import ENV_NAMES, env_spec

__all__ = ["SeedStats", "action_seconds", "env_dt", "final_performance", "finite_episodes", "learning_curve", "mean_std",
           "nonfinite_episodes", "real_time"]

#: the episode streams of a results file: (returns field, steps field, lengths field)
STREAMS = (("episode_returns", "episode_steps", "episode_lengths"), ("eval_returns", "eval_steps", "eval_lengths"))


class SeedStats(NamedTuple):
    """:func:`mean_std` of one table cell."""

    mean: float
    std: float
    counted: int  # seeds with a finite metric: those the mean and std are over
    left_out: tuple[int, ...]  # positions of the seeds whose metric is not finite (no finite episode)


def mean_std(values: list[float]) -> SeedStats:
    """Mean and (population) standard deviation over seeds of the finite values, how many those are, and the
    positions of the others: a seed without a finite metric cannot be averaged, and the caller names it."""
    values = np.asarray(values, dtype=float)
    finite = np.isfinite(values)
    left_out = tuple(int(i) for i in np.flatnonzero(~finite))
    if not finite.any():
        return SeedStats(float("nan"), float("nan"), 0, left_out)
    return SeedStats(float(values[finite].mean()), float(values[finite].std()), int(finite.sum()), left_out)


def _returns(result: RunResults, name: str) -> np.ndarray:
    # null (strict JSON's non-finite value) reads as None, or as NaN once the results file maps it back
    return np.asarray([np.nan if v is None else v for v in getattr(result, name)], dtype=float)


def nonfinite_episodes(result: RunResults) -> list[tuple[str, int, int]]:
    """``(field, index, env_step)`` of every episode (training and evaluation) whose return is not finite, e.g.
    ``("episode_returns", 3, 800)``: the fourth training episode, which ended at env step 800."""
    found = []
    for returns, steps, _ in STREAMS:
        values, ends = _returns(result, returns), getattr(result, steps)
        found += [(returns, int(i), int(ends[i]) if i < len(ends) else -1) for i in np.flatnonzero(~np.isfinite(values))]
    return found


def finite_episodes(result: RunResults) -> RunResults:
    """A copy of ``result`` without its non-finite episodes (in both streams); ``result`` itself if it has none.

    Its metric is then the mean of the finite episodes of the window, and its curve is made of them."""
    changes = {}
    for returns, steps, lengths in STREAMS:
        keep = np.isfinite(_returns(result, returns))
        if not keep.all():
            for name in (returns, steps, lengths):
                values = getattr(result, name)
                changes[name] = [v for v, k in zip(values, keep) if k] if len(values) == len(keep) else list(values)
    return dataclasses.replace(result, **changes) if changes else result


def learning_curve(result: RunResults, *, iteration_steps: int | None = None, smoothing: int = 5
                   ) -> tuple[np.ndarray, np.ndarray]:
    """``(steps, returns)``: at the end of each iteration, the mean return of the episodes that ended in the
    last ``smoothing`` iterations (the paper's sliding window of 5 iterations).

    An iteration is ``iteration_steps`` env steps, by default the recipe's ``frames_per_batch`` (one
    collection-and-update cycle). Iterations before the first finished episode are left out; windows with
    no episode repeat the previous value. Non-finite episodes are left out (:func:`finite_episodes`)."""
    if iteration_steps is None:
        iteration_steps = int(result.config.get("frames_per_batch") or 1000)
    if iteration_steps < 1 or smoothing < 1:
        raise ValueError(f"need iteration_steps >= 1 and smoothing >= 1, got {iteration_steps}, {smoothing}")
    episode_steps, episode_returns = finite_episodes(result).metric_episodes()  # the stream the paper's metric uses
    if not episode_returns:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    ends = np.asarray(episode_steps)
    returns = np.asarray(episode_returns, dtype=float)
    last = max(result.env_steps, int(ends[-1]))
    steps = np.arange(iteration_steps, last + iteration_steps, iteration_steps)
    steps[-1] = min(steps[-1], last)
    values = np.full(len(steps), np.nan)
    for i, step in enumerate(steps):
        mask = (ends <= step) & (ends > step - smoothing * iteration_steps)
        if mask.any():
            values[i] = returns[mask].mean()
        elif i and np.isfinite(values[i - 1]):
            values[i] = values[i - 1]
    keep = np.isfinite(values)
    return steps[keep], values[keep]


def action_seconds(result: RunResults) -> float | None:
    """Mean seconds the run's policy (or planner) took per action, if the recipe measured it."""
    value = result.metrics.get("action_selection_s")
    return None if value is None else float(value)


def env_dt(env: str) -> float | None:
    """The env's time step in seconds, where the harness knows it (the suite's envs); None for the others."""
    return env_spec(env).dt if env in ENV_NAMES else None


def real_time(result: RunResults) -> bool | None:
    """Whether action selection is faster than the env's time step (the paper's real-time test); None where the
    run did not time its actions or the env's time step is not known (:func:`env_dt`)."""
    seconds, dt = action_seconds(result), env_dt(result.env)
    return None if seconds is None or dt is None else seconds < dt
