"""Multi-process training under ``torchrun``: process-group set-up, a deterministic sharded sampler,
and small collective helpers. Without ``torchrun`` (no ``WORLD_SIZE`` in the environment) everything
degrades to a single process.

NCCL is the backend on CUDA, gloo on CPU. Only rank 0 writes checkpoints, logs and plots.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np
import torch
import torch.distributed as dist


@dataclass(frozen=True)
class ProcessInfo:
    """This process's place in the run."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        """True on the rank that writes outputs."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        """True when more than one process takes part."""
        return self.world_size > 1


def init_distributed(device: torch.device) -> ProcessInfo:
    """Joins the process group that ``torchrun`` describes (env ``RANK``, ``WORLD_SIZE``, ...)."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if world_size <= 1:
        return ProcessInfo()
    info = ProcessInfo(int(os.environ["RANK"]), world_size, int(os.environ.get("LOCAL_RANK", "0")))
    if not dist.is_initialized():
        backend = "nccl" if device.type == "cuda" else "gloo"
        if device.type == "cuda":
            torch.cuda.set_device(device)
        dist.init_process_group(backend=backend, rank=info.rank, world_size=world_size)
    return info


def close_distributed() -> None:
    """Leaves the process group, if one was joined."""
    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def barrier(info: ProcessInfo) -> None:
    """Waits for every rank."""
    if info.distributed:
        dist.barrier()


def all_reduce_sum(values: torch.Tensor, info: ProcessInfo) -> torch.Tensor:
    """The element-wise sum over ranks (returns ``values`` itself on one process)."""
    if info.distributed:
        values = values.clone()
        dist.all_reduce(values, op=dist.ReduceOp.SUM)
    return values


def epoch_order(num_items: int, seed: int, epoch: int) -> np.ndarray:
    """The shuffled item order of ``epoch``: a pure function of ``(seed, epoch)``, so resuming
    mid-epoch reproduces it exactly without saving any sampler state."""
    return np.random.default_rng([seed, epoch]).permutation(num_items)


def steps_in_epoch(num_items: int, batch_size: int, info: ProcessInfo, cap: int | None = None) -> int:
    """Full steps per epoch (the last incomplete global batch is dropped, as the authors do)."""
    steps = num_items // (batch_size * info.world_size)
    return min(steps, cap) if cap is not None else steps


def rank_indices(num_items: int, batch_size: int, seed: int, epoch: int, info: ProcessInfo,
                 first_step: int = 0, steps: int | None = None) -> list[int]:
    """This rank's items for steps ``first_step ..`` of ``epoch``, in batch order.

    Step ``s`` takes the global slice ``order[s*B*W : (s+1)*B*W]``; rank ``r`` gets its ``r``-th ``B``.
    """
    order = epoch_order(num_items, seed, epoch)
    total = steps_in_epoch(num_items, batch_size, info) if steps is None else steps
    per_step = batch_size * info.world_size
    indices: list[int] = []
    for step in range(first_step, total):
        start = step * per_step + info.rank * batch_size
        indices.extend(int(i) for i in order[start:start + batch_size])
    return indices


def shard(num_items: int, info: ProcessInfo) -> list[int]:
    """Items ``rank, rank + W, ...``: this rank's share of an evaluation pass (every item once overall)."""
    return list(range(info.rank, num_items, info.world_size))
