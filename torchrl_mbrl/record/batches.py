"""A run's batch schedule: the env-step ranges of its loop, and the join of a collector's batches into them."""
from __future__ import annotations

import math
from contextlib import nullcontext
from typing import Callable, ContextManager, Iterable, Iterator

import torch
from tensordict import TensorDictBase

__all__ = ["BatchSchedule"]


class BatchSchedule:
    """The batches of a run of ``total_steps`` env steps: the random phase (``random_steps``, a batch of its own, so
    the first fit sees exactly those steps), then ``frames_per_batch`` steps each (None: the rest in one batch), the
    last one short when the budget says so.

    Args:
        total_steps: the env-step budget.
        random_steps: the uniform random steps the run starts with (the collector's ``init_random_frames``).
        frames_per_batch: env steps per batch after the random phase; None: one batch.

    Examples:
        >>> schedule = BatchSchedule(1000, random_steps=300, frames_per_batch=200)
        >>> schedule.batches()
        [(0, 300), (300, 500), (500, 700), (700, 900), (900, 1000)]
        >>> schedule.collector_frames  # divides the random phase, each batch and the budget
        100
        >>> schedule.batches(start=700)  # what a run resumed at env step 700 has left
        [(700, 900), (900, 1000)]
    """

    def __init__(self, total_steps: int, random_steps: int = 0, frames_per_batch: int | None = None):
        if total_steps < 1:
            raise ValueError(f"need total_steps >= 1, got {total_steps}")
        if (frames_per_batch is not None and frames_per_batch < 1) or random_steps < 0:
            raise ValueError(f"need frames_per_batch >= 1 and random_steps >= 0, got {frames_per_batch}, {random_steps}")
        self.total_steps, self.random_steps, self.frames_per_batch = int(total_steps), int(random_steps), frames_per_batch

    @property
    def collector_frames(self) -> int:
        """The ``frames_per_batch`` to build the collector with: the largest step count dividing the random phase,
        the batch and the budget, so that :meth:`join` makes the run's batches exactly."""
        return math.gcd(self.frames_per_batch or self.total_steps, self.random_steps, self.total_steps)

    def batch_end(self, step: int) -> int:
        """Where the batch that starts at env step ``step`` ends."""
        total, random_steps = self.total_steps, self.random_steps
        if step < random_steps:
            return min(random_steps, total)
        if self.frames_per_batch is None:
            return total
        return min(random_steps + ((step - random_steps) // self.frames_per_batch + 1) * self.frames_per_batch, total)

    def batches(self, start: int = 0) -> list[tuple[int, int]]:
        """The ``(start, end)`` env-step ranges of the batches from env step ``start`` (a resume's position) on."""
        out = []
        while start < self.total_steps:
            out.append((start, self.batch_end(start)))
            start = out[-1][1]
        return out

    def join(self, collector: Iterable[TensorDictBase], start: int, *, batch_end: Callable[[int], int] | None = None,
             timed: Callable[[], ContextManager] = nullcontext) -> Iterator[TensorDictBase]:
        """The run's batches from env step ``start`` to ``total_steps``, each joined (along time) from the
        collector's batches. ``batch_end``: a schedule of the recipe's own (the env step at which the batch that
        starts at a given step ends; default :meth:`batch_end`), whose every batch the collector's
        ``frames_per_batch`` must divide. ``timed()``: the context each of the collector's batches is drawn in
        (the run's ``"acting"`` phase)."""
        schedule = batch_end or self.batch_end

        def end_of(step: int) -> int:
            end = schedule(step)
            if not step < end <= self.total_steps:
                raise ValueError(f"the batch starting at env step {step} must end after it and by total_steps="
                                 f"{self.total_steps}; the schedule says {end}")
            return end

        step, parts = start, []
        end = end_of(step)
        batches = iter(collector)
        while True:
            with timed():  # the collector's own time: env steps plus the policy or planner
                part = next(batches, None)
            if part is None:
                return
            parts.append(part)
            step += part.numel()
            if step > end:
                raise ValueError(f"the collector's batches of {part.numel()} steps overshoot the run's batch ending at "
                                 f"env step {end}: build it with frames_per_batch=run.collector_frames "
                                 f"({self.collector_frames})")
            if step < end:
                continue
            yield parts[0] if len(parts) == 1 else torch.cat(parts, dim=parts[0].batch_dims - 1)
            if step >= self.total_steps:
                return
            parts, end = [], end_of(step)
