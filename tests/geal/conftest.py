"""Shared fixtures of the geal tests."""
import pytest
import torch


@pytest.fixture
def one_torch_thread():
    """Model tests use tiny tensors: one thread avoids OpenMP barrier stalls on a loaded machine
    (measured 10x slower with 2 threads under load) and makes the run times predictable."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)
