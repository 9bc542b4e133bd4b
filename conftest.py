"""Test-session settings shared by the tests and the doctests."""
from __future__ import annotations

import os

import pytest
import torch

if os.environ.get("PYTEST_XDIST_WORKER"):
    # one torch thread per xdist worker: workers x threads must not exceed the cores, or small ops slow down 20-60x
    torch.set_num_threads(1)
    os.environ["OMP_NUM_THREADS"] = os.environ["MKL_NUM_THREADS"] = "1"  # recipe subprocesses too


@pytest.fixture
def one_thread():
    """Pin torch to one thread for the test: learning tests run beside other work, and the CG and line search
    of TRPO-based recipes amplify multi-threaded matmuls' last-bit differences into different (if equally good)
    runs, which would break bitwise resume comparisons."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)
