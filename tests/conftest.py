"""Shared pytest fixtures."""

import pytest


@pytest.fixture
def one_thread():
    """Tiny tensors run fastest (and immune to a busy machine) on one intra-op torch thread."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)
