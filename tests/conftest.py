"""Shared pytest fixtures."""

from __future__ import annotations

import random

import numpy as np
import pytest
import torch


@pytest.fixture(autouse=True)
def _restore_rng_state():
    """Seeds torch with 0 before every test and restores all global RNG states after it.

    Every test starts from the same torch state (results do not depend on test order or on which
    tests ran before), and may seed or consume the global generators (torch CPU and CUDA, numpy,
    ``random``) freely.
    """
    torch_state = torch.get_rng_state()
    numpy_state = np.random.get_state()
    python_state = random.getstate()
    cuda_state = torch.cuda.get_rng_state_all() if torch.cuda.is_available() else None
    torch.manual_seed(0)
    try:
        yield
    finally:
        torch.set_rng_state(torch_state)
        np.random.set_state(numpy_state)
        random.setstate(python_state)
        if cuda_state is not None:
            torch.cuda.set_rng_state_all(cuda_state)
