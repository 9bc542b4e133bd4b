"""Independent seeds from one: each random stream of a run (env, planner, model fitting, ...) gets its own."""
from __future__ import annotations

import numpy as np
import torch

__all__ = ["generator", "spawn_seeds"]


def spawn_seeds(seed: int, n: int) -> list[int]:
    """``n`` statistically independent 32-bit seeds derived from ``seed`` (``numpy.random.SeedSequence``),
    so streams seeded from one run seed never share draws.

    Examples:
        >>> a, b = spawn_seeds(0, 2)
        >>> a != b and spawn_seeds(0, 2) == [a, b]
        True
    """
    return [int(s.generate_state(1)[0]) for s in np.random.SeedSequence(seed).spawn(n)]


def generator(seed: int | None, device: torch.device | str = "cpu") -> torch.Generator:
    """A seeded ``torch.Generator`` on ``device``, or one seeded by a draw from the global RNG when ``seed`` is
    None, so that ``torch.manual_seed`` still fixes an unseeded stream (a bare ``torch.Generator()`` would start
    from the same fixed default state in every run).

    Examples:
        >>> a, b = generator(3), generator(3)
        >>> torch.equal(torch.rand(2, generator=a), torch.rand(2, generator=b))
        True
        >>> _ = torch.manual_seed(0); x = torch.rand(2, generator=generator(None))
        >>> _ = torch.manual_seed(0); torch.equal(x, torch.rand(2, generator=generator(None)))
        True
    """
    stream = torch.Generator(device=device)
    stream.manual_seed(seed if seed is not None else int(torch.randint(2**62, ())))
    return stream
