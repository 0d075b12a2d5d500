import os

import pytest
import torch

# the demo CLI compiles its step by default (torch_hri.hri.engine): tests that run it are about other things
# and would each pay a compile, so they run eager; the engine's own tests ask for --engine compiled
os.environ.setdefault("TORCH_HRI_ENGINE", "eager")


@pytest.fixture(scope="module")
def float64_one_thread():
    """float64 default dtype and one torch thread for a test module; both restored afterwards.

    The outer-loop checks are written for float64, and their small latency-bound kernels are faster
    on one thread and immune to oversubscription on shared CI cores.
    """
    n, dt = torch.get_num_threads(), torch.get_default_dtype()
    torch.set_num_threads(1)
    torch.set_default_dtype(torch.float64)
    yield
    torch.set_num_threads(n)
    torch.set_default_dtype(dt)


@pytest.fixture(scope="module")
def one_thread():
    """One torch thread for a test module (restored afterwards): its small kernels are latency-bound."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
