"""``--device`` as a torch device: the names it takes and the one-line errors for the others."""

from __future__ import annotations

import pytest
import torch

from aarmvs.device import resolve_device
from aarmvs.errors import AarmvsError


def test_cpu_and_auto() -> None:
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")


@pytest.mark.parametrize("name", ["tpu", "gpu0", "cuda:x"])
def test_unknown_device_is_refused(name: str) -> None:
    with pytest.raises(AarmvsError, match="unknown device"):
        resolve_device(name)


def test_a_gpu_that_is_not_there_is_refused() -> None:
    with pytest.raises(AarmvsError, match="GPU|CUDA"):
        resolve_device(f"cuda:{torch.cuda.device_count()}")
    if torch.cuda.is_available():
        assert resolve_device("cuda", local_rank=0) == torch.device("cuda", 0)
