"""Running the pipeline under ``torchrun``: shard the reference views over ranks, then meet.

``torchrun --nproc-per-node 2 -m aarmvs.cli reconstruct ...`` (or the ``aarmvs`` script) sets
``WORLD_SIZE``, ``RANK`` and ``LOCAL_RANK``; :func:`setup_distributed` then joins the process group
(gloo on the CPU, nccl on CUDA with device ``cuda:LOCAL_RANK``). Each rank computes and writes its
own share of the views (``views[rank::world_size]``); :meth:`DistributedContext.agree` is the barrier
after which rank 0 alone fuses. A single process without those variables gets a trivial context.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from datetime import timedelta
from typing import Sequence, TypeVar

import torch

from aarmvs.errors import AarmvsError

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
        """True on the rank that writes shared outputs (settings, fusion, reports)."""
        return self.rank == 0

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

    def _collective_device(self) -> torch.device:
        import torch.distributed as dist

        return torch.device("cuda", self.local_rank) if dist.get_backend() == "nccl" else torch.device("cpu")

    def close(self) -> None:
        """Leaves the process group."""
        if self.initialized:
            import torch.distributed as dist

            if dist.is_initialized():
                dist.destroy_process_group()


def resolve_device(requested: str, context: DistributedContext | None = None) -> torch.device:
    """``"cpu"``, ``"cuda"`` or ``"auto"`` as a torch device (``cuda:LOCAL_RANK`` under torchrun)."""
    local_rank = context.local_rank if context is not None else 0
    if requested == "auto":
        requested = "cuda" if torch.cuda.is_available() else "cpu"
    if requested == "cpu":
        return torch.device("cpu")
    if requested == "cuda":
        if not torch.cuda.is_available():
            raise AarmvsError("--device cuda: no CUDA device is available here (use --device cpu)")
        if local_rank >= torch.cuda.device_count():
            raise AarmvsError(f"LOCAL_RANK {local_rank} has no GPU: only {torch.cuda.device_count()} are visible")
        return torch.device("cuda", local_rank)
    raise AarmvsError(f"unknown device {requested!r}: use cpu, cuda or auto")


def setup_distributed(device: str = "auto") -> DistributedContext:
    """Joins the torchrun process group if this process was started by torchrun; else a single rank."""
    world_size = int(os.environ.get("WORLD_SIZE", "1"))
    if world_size <= 1:
        return DistributedContext()
    import torch.distributed as dist

    rank = int(os.environ["RANK"])
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    context = DistributedContext(rank, world_size, local_rank, initialized=True)
    use_cuda = resolve_device(device, context).type == "cuda"
    if use_cuda:
        torch.cuda.set_device(local_rank)
    if not dist.is_initialized():
        dist.init_process_group("nccl" if use_cuda else "gloo", timeout=BARRIER_TIMEOUT)
    return context
