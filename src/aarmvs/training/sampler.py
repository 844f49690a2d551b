"""Multi-process training under ``torchrun``: a deterministic sharded sampler. The process group
itself (set-up, collectives, leaving it) is :mod:`aarmvs.distributed`, shared with the pipeline.
Without ``torchrun`` (no ``WORLD_SIZE`` in the environment) everything degrades to a single process.

NCCL is the backend on CUDA, gloo on CPU. Only rank 0 writes checkpoints, logs and plots.
"""

from __future__ import annotations

import numpy as np

from aarmvs.distributed import DistributedContext


def epoch_order(num_items: int, seed: int, epoch: int) -> np.ndarray:
    """The shuffled item order of ``epoch``: a pure function of ``(seed, epoch)``, so resuming
    mid-epoch reproduces it exactly without saving any sampler state."""
    return np.random.default_rng([seed, epoch]).permutation(num_items)


def steps_in_epoch(num_items: int, batch_size: int, info: DistributedContext, cap: int | None = None) -> int:
    """Full steps per epoch (the last incomplete global batch is dropped, as the authors do)."""
    steps = num_items // (batch_size * info.world_size)
    return min(steps, cap) if cap is not None else steps


def rank_indices(num_items: int, batch_size: int, seed: int, epoch: int, info: DistributedContext,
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


def shard(num_items: int, info: DistributedContext) -> list[int]:
    """Items ``rank, rank + W, ...``: this rank's share of an evaluation pass (every item once overall)."""
    return info.shard(range(num_items))
