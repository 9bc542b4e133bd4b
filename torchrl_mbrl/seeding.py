"""Independent seeds from one: each random stream of a run (env, planner, model fitting, ...) gets its own."""
from __future__ import annotations

import numpy as np

__all__ = ["spawn_seeds"]


def spawn_seeds(seed: int, n: int) -> list[int]:
    """``n`` statistically independent 32-bit seeds derived from ``seed`` (``numpy.random.SeedSequence``),
    so streams seeded from one run seed never share draws.

    Examples:
        >>> a, b = spawn_seeds(0, 2)
        >>> a != b and spawn_seeds(0, 2) == [a, b]
        True
    """
    return [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(n)]
