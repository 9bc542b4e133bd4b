"""What a recipe's run is made of: its batches, its warm-up and the model fits after each batch.

Each recipe declares, beside its ``train``, a ``schedule(cfg, total_steps) -> Plan`` built from these pieces,
its ``DISPLAY_NAME`` and its ``PAPER_KEY``; the harness reads them through
:class:`torchrl_mbrl.bench.config.Recipe` (``plan``, ``display_name``, ``paper_key``), and
``benchmarks/recipe_wallclock.py`` projects a short run's seconds onto the full run's plan.

Examples:
    >>> run_batches(10, random_steps=3, frames_per_batch=4)
    [(0, 3), (3, 7), (7, 10)]
    >>> stored_rows(run_batches(10, 3, 4), lambda i, start, end: end - start, capacity=6)
    [(3, None), (6, None), (6, None)]
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

from torchrl_mbrl.record.batches import BatchSchedule

__all__ = ["MODEL_FITS", "Plan", "cut_batches", "replay_plan", "run_batches", "stored_rows"]

MODEL_FITS = ("per_round", "per_minibatch_step", "per_row_evaluation")


@dataclass
class Plan:
    """How a recipe spends a run: the short run's budget and the full run's batches, warm-up and model fits.

    Batches ending by ``acting_from`` (the random phase) are acting's warm-up, those ending by ``rounds_from`` have
    no updates (or updates of their own kind), and everything in batches ending by ``fixed_until`` happens once
    (MB-MF's pretraining, GPS while its dynamics window fills): those parts are taken as measured.

    Args:
        budget: env steps of a short run that gets past the warm-up and through a round or two of updates.
        batches: ``(start, end)`` env steps of every batch of the full run, as ``Run.collect`` cuts them.
        acting_from: the env step the policy or planner acts from (before it: uniform random actions).
        rounds_from: batches ending by this step have no updates.
        fixed_until: what happens in the batches ending by this step happens once.
        skips_last_round: no update after the last batch (nothing would use it).
        model_fit: how the model fits scale: ``per_round`` (a fixed amount per batch), ``per_minibatch_step``
            (a DynamicsTrainer over every stored row, ``fit_rows``), ``per_row_evaluation`` (a GP's objective,
            O(rows) per evaluation).
        fit_rows: per fit of the full run, ``(rows fitted, newest rows passed apart)``.
        checkpoint_every: the recipe's ``checkpoint_every`` (0: the final checkpoint only).
    """

    budget: int
    batches: list[tuple[int, int]]
    acting_from: int = 0
    rounds_from: int = 0
    fixed_until: int = 0
    skips_last_round: bool = False
    model_fit: str = "per_round"
    fit_rows: list[tuple[int, int | None]] = field(default_factory=list)
    checkpoint_every: int = 0

    def __post_init__(self):
        if self.model_fit not in MODEL_FITS:
            raise ValueError(f"unknown model_fit {self.model_fit!r}; valid: {', '.join(MODEL_FITS)}")


def run_batches(total: int, random_steps: int = 0, frames_per_batch: int | None = None) -> list[tuple[int, int]]:
    """The batches of a run of ``total`` env steps as ``Run.collect`` cuts them: the random phase, then
    ``frames_per_batch`` each (None: one batch), the last one short if the budget says so."""
    return BatchSchedule(total, random_steps, frames_per_batch).batches()


def cut_batches(total: int, batch_end: Callable[[int], int]) -> list[tuple[int, int]]:
    """The batches of a run of ``total`` env steps whose batch starting at step ``s`` ends at ``batch_end(s)``
    (the ``batch_end`` a recipe with phases of their own passes to ``Run.collect``)."""
    batches, step = [], 0
    while step < total:
        batches.append((step, batch_end(step)))
        step = batches[-1][1]
    return batches


def stored_rows(batches: list[tuple[int, int]], added: Callable[[int, int, int], int], capacity: int, *,
                newest: bool = False, skip_last: bool = False) -> list[tuple[int, int | None]]:
    """``(rows fitted, newest rows)`` of the fit after each batch.

    Args:
        batches: the run's ``(start, end)`` batches.
        added: ``added(i, start, end)``, the rows the recipe stores from batch ``i``.
        capacity: the buffer's size: it holds at most this many rows.
        newest: the batch is passed to the fit apart from the buffer (the newest rows: ``(stored + new, new)``);
            else the fit sees the buffer with the batch in it (``(stored, None)``).
        skip_last: no fit after the last batch.
    """
    fits, stored = [], 0
    for i, (start, end) in enumerate(batches[:-1] if skip_last else batches):
        new = added(i, start, end)
        fits.append((min(stored, capacity) + new, new) if newest else (min(stored + new, capacity), None))
        stored += new
    return fits


def replay_plan(total_steps: int, frames_per_batch: int, *, warmup_steps: int, random_steps: int = 0,
                checkpoint_every: int = 0) -> Plan:
    """The replay-buffer learners' plan (SAC, TD3, SVG): the random phase, then batches of ``frames_per_batch``;
    updates start with the first batch that ends after the warm-up (the random phase counts as warm-up). A short
    run gets two batches of updates."""
    warmup = max(random_steps, warmup_steps)
    return Plan(math.ceil(warmup / frames_per_batch) * frames_per_batch + 2 * frames_per_batch,
                run_batches(total_steps, random_steps, frames_per_batch), acting_from=random_steps,
                rounds_from=warmup, checkpoint_every=checkpoint_every)
