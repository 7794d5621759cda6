"""The offset solvers here are small and bound by latency: on a loaded two-core machine two
torch threads fight over the cores (the consensus fit of test_consensus measured 46 s with
two threads, 8 s with one), so these tests run on one."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)
