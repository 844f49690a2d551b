"""The device choice: ``--device`` (``cpu``, ``cuda``, ``cuda:N``, ``auto``) as a torch device."""

from __future__ import annotations

import torch

from aarmvs.errors import AarmvsError


def resolve_device(requested: str, local_rank: int = 0) -> torch.device:
    """``cpu``, ``cuda``, ``cuda:N`` or ``auto`` as a torch device.

    ``cuda`` and ``auto`` (when CUDA is available) give this process's GPU, ``cuda:LOCAL_RANK``.
    """
    if requested == "auto":
        requested = "cuda" if torch.cuda.is_available() else "cpu"
    try:
        device = torch.device(requested)
    except (RuntimeError, TypeError):
        raise AarmvsError(f"unknown device {requested!r}: use cpu, cuda, cuda:N or auto") from None
    if device.type == "cpu":
        return device
    if device.type != "cuda":
        raise AarmvsError(f"unknown device {requested!r}: use cpu, cuda, cuda:N or auto")
    if not torch.cuda.is_available():
        raise AarmvsError(f"--device {requested}: no CUDA device is available here (use --device cpu)")
    index = local_rank if device.index is None else device.index
    if index >= torch.cuda.device_count():
        raise AarmvsError(f"--device {requested}: GPU {index} is not visible (only {torch.cuda.device_count()} are)")
    return torch.device("cuda", index)
