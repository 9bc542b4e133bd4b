"""torchrl_mbrl: model-based RL building blocks for TorchRL, and the MBBL benchmark rebuilt on them."""
from __future__ import annotations

import importlib.util

# tensordict 0.14 looks pandas up on every TensorDictModule write unless it is already imported
if importlib.util.find_spec("pandas") is not None:
    import pandas  # noqa: F401

__version__ = "0.1.0"
