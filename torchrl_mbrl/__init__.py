"""torchrl_mbrl: model-based RL building blocks for TorchRL, and the MBBL benchmark rebuilt on them."""
from __future__ import annotations

# the torchrl / tensordict version differences, patched once before any block runs
from torchrl_mbrl import compat  # noqa: F401

__version__ = "0.1.0"
