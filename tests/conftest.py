"""Fixtures shared by the test modules."""

from __future__ import annotations

import pytest
import torch


@pytest.fixture(scope="module")
def single_thread():
    """One torch thread for the module: tiny tensors gain nothing from a second one, and on a shared
    CPU waiting for it costs more than it gives. Use with ``pytest.mark.usefixtures``."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.fixture(scope="session")
def fast_reconstruction(tmp_path_factory):
    """A generated scene and its ``reconstruct --preset fast`` output (see ``tests/reconstructed.py``)."""
    from tests.reconstructed import reconstruct_fast_scene

    return reconstruct_fast_scene(tmp_path_factory.mktemp("fast"))
