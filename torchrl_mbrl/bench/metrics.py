"""The paper's metrics on results files: final performance, seed statistics, learning curves, timing."""
from __future__ import annotations

import numpy as np

from torchrl_mbrl.suite import env_spec
from torchrl_mbrl.record.results import RunResults, final_performance  # the metric is defined with the results

__all__ = ["action_seconds", "final_performance", "learning_curve", "mean_std", "real_time"]


def mean_std(values: list[float]) -> tuple[float, float, int]:
    """Mean and (population) standard deviation over seeds, ignoring NaN runs; and how many counted."""
    values = np.asarray([v for v in values if np.isfinite(v)], dtype=float)
    if not values.size:
        return float("nan"), float("nan"), 0
    return float(values.mean()), float(values.std()), int(values.size)


def learning_curve(result: RunResults, *, iteration_steps: int | None = None, smoothing: int = 5
                   ) -> tuple[np.ndarray, np.ndarray]:
    """``(steps, returns)``: at the end of each iteration, the mean return of the episodes that ended in the
    last ``smoothing`` iterations (the paper's sliding window of 5 iterations).

    An iteration is ``iteration_steps`` env steps, by default the recipe's ``frames_per_batch`` (one
    collection-and-update cycle). Iterations before the first finished episode are left out; windows with
    no episode repeat the previous value."""
    if iteration_steps is None:
        iteration_steps = int(result.config.get("frames_per_batch") or 1000)
    if iteration_steps < 1 or smoothing < 1:
        raise ValueError(f"need iteration_steps >= 1 and smoothing >= 1, got {iteration_steps}, {smoothing}")
    episode_steps, episode_returns = result.metric_episodes()  # the stream the paper's metric uses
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


def real_time(result: RunResults) -> bool | None:
    """Whether action selection is faster than the env's time step (the paper's real-time test)."""
    seconds = action_seconds(result)
    return None if seconds is None else seconds < env_spec(result.env).dt
