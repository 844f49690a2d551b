"""Running under ``torchrun``: the process group that the pipeline and the training share.

``torchrun --nproc-per-node 2 ...`` sets ``WORLD_SIZE``, ``RANK`` and ``LOCAL_RANK``;
:func:`setup_distributed` then joins the process group (gloo on the CPU, nccl on CUDA with device
``cuda:LOCAL_RANK``). A single process without those variables gets a trivial context, on which every
collective is a no-op. Rank 0 alone writes shared outputs (settings, fusion, checkpoints, reports).

The pipeline shards the reference views (``views[rank::world_size]``) and meets at
:meth:`DistributedContext.agree` before rank 0 fuses; the training's sampler helpers live in
:mod:`aarmvs.training.sampler`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from datetime import timedelta
from typing import Sequence, TypeVar

import torch

from aarmvs.device import resolve_device

T = TypeVar("T")

# Depth maps on a CPU can take hours for a large scene; the default 30 min barrier timeout is too short.
BARRIER_TIMEOUT = timedelta(hours=12)


@dataclass(frozen=True)
class DistributedContext:
    """This process's place in a (possibly trivial) group of workers."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0
    initialized: bool = False

    @property
    def is_main(self) -> bool:
        """True on the rank that writes shared outputs (settings, fusion, checkpoints, reports)."""
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        """True when more than one process takes part."""
        return self.world_size > 1

    def shard(self, items: Sequence[T]) -> list[T]:
        """This rank's share: every ``world_size``-th item starting at ``rank``."""
        return list(items)[self.rank :: self.world_size]

    def agree(self, ok: bool = True) -> bool:
        """A barrier that also tells whether every rank succeeded (so no rank waits for a failed one)."""
        if not self.initialized:
            return ok
        import torch.distributed as dist

        flag = torch.tensor([1 if ok else 0], dtype=torch.int32, device=self._collective_device())
        dist.all_reduce(flag, op=dist.ReduceOp.MIN)
        return bool(flag.item())

    def barrier(self) -> None:
        """Waits for every rank."""
        if self.initialized:
            import torch.distributed as dist

            dist.barrier()

    def all_reduce_sum(self, values: torch.Tensor) -> torch.Tensor:
        """The element-wise sum over ranks (returns ``values`` itself on one process)."""
        if self.initialized:
            import torch.distributed as dist

            values = values.clone()
            dist.all_reduce(values, op=dist.ReduceOp.SUM)
        return values

    def _collective_device(self) -> torch.device:
        import torch.distributed as dist

        return torch.device("cuda", self.local_rank) if dist.get_backend() == "nccl" else torch.device("cpu")

    def close(self) -> None:
        """Leaves the process group, if this context joined one."""
        if self.initialized:
            close_distributed()


def close_distributed() -> None:
    """Leaves the process group, if one was joined (also where no context was returned)."""
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        dist.destroy_process_group()


def setup_distributed(device: str | torch.device = "auto") -> DistributedContext:
    """Joins the torchrun process group if this process was started by torchrun; else a single rank.

    ``device`` is either a name for :func:`resolve_device` or a device already chosen (its type
    picks the backend; a CUDA device becomes this process's current one).
    """
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if world_size <= 1:
        return DistributedContext()
    import torch.distributed as dist

    rank = int(os.environ["RANK"])
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    context = DistributedContext(rank, world_size, local_rank, initialized=True)
    if not isinstance(device, torch.device):
        device = resolve_device(device, local_rank)
    use_cuda = device.type == "cuda"
    if use_cuda:
        torch.cuda.set_device(device)
    if not dist.is_initialized():
        dist.init_process_group("nccl" if use_cuda else "gloo", rank=rank, world_size=world_size,
                                timeout=BARRIER_TIMEOUT)
    return context
