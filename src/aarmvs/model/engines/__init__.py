"""Inference engines: two implementations of the depth sweep, one interface, tested equal.

- ``reference`` (:mod:`.reference`): module by module; training, float64 and ``engine="reference"``.
- ``fused`` (:mod:`.fused`): pixel-major buffers, a gather warp that also subtracts the reference,
  fused in-place gates; the default without autograd in float32 or bfloat16.

Each engine gives a sweep object whose ``score(depth)`` runs the next hypothesis and returns its score
slice ``(B, H, W)``; :func:`sweep_winners` streams those slices through the online softmax, so memory is
O(H*W) for any number of hypotheses. :func:`choose_engine` decides once per call.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import torch

from aarmvs.errors import AarmvsError
from aarmvs.model.engines.compiled import resolve_kernels
from aarmvs.model.engines.fused import FusedSweep
from aarmvs.model.engines.kernel_cache import record_compiled
from aarmvs.model.engines.reference import ReferenceSweep
from aarmvs.model.streaming import OnlineSoftmaxArgmax

if TYPE_CHECKING:
    from aarmvs.model.network import AARMVSNet

#: ``engine=`` values: "fused", "reference", or "auto" (fused whenever it applies).
ENGINES = ("auto", "fused", "reference")


def engine_dtype(dtype: torch.dtype, device_type: str) -> torch.dtype:
    """bfloat16 under CPU/CUDA bfloat16 autocast, else ``dtype`` (the features')."""
    if torch.is_autocast_enabled(device_type) and torch.get_autocast_dtype(device_type) == torch.bfloat16:
        return torch.bfloat16
    return dtype


def choose_engine(engine: str, dtype: torch.dtype) -> str:
    """"fused" or "reference" for the requested ``engine`` and the engine dtype; raises on a bad request."""
    if engine not in ENGINES:
        raise AarmvsError(f"inference engine must be one of {', '.join(ENGINES)}, got {engine!r}")
    fused_applies = not torch.is_grad_enabled() and dtype in (torch.float32, torch.bfloat16)
    if engine == "fused" and not fused_applies:
        raise AarmvsError("the fused inference engine needs no autograd and float32 or bfloat16 features")
    return "fused" if fused_applies and engine != "reference" else "reference"


@dataclass(frozen=True)
class ViewFeatures:
    """The features of ``batch`` reference views with ``views`` views each (reference first), given one
    view at a time: ``get(item, view) -> (C, H, W)``, so that the fused engine copies each straight into
    its table (and a caller may compute them on the fly) while the reference engine stacks them."""

    batch: int
    views: int
    get: Callable[[int, int], torch.Tensor]

    def stacked(self) -> torch.Tensor:
        """``(B, V, C, H, W)``."""
        return torch.stack([torch.stack([self.get(b, v) for v in range(self.views)]) for b in range(self.batch)])


def _sweeps(network: AARMVSNet, features: ViewFeatures, projections: torch.Tensor, engine: str,
            dtype: torch.dtype) -> Iterator[tuple[slice, object]]:
    """``(batch items, sweep)`` pairs; the fused engine takes one item at a time, built only when reached."""
    if engine == "reference":
        yield slice(None), ReferenceSweep(network, features.stacked(), projections)
        return
    for item in range(features.batch):
        yield slice(item, item + 1), FusedSweep(network, lambda view: features.get(item, view), projections[item].float(), dtype)


@contextlib.contextmanager
def flushed_subnormals(enabled: bool) -> Iterator[None]:
    """Within the block, the CPU flushes subnormal floats (below 1.2e-38) to zero in this thread.

    Gates and cell states of the ConvLSTM decay into that range on real scenes, where arithmetic on
    subnormals is about a hundred times slower (cell 0's update: 28 ms against 6 ms at 320x240); values
    that small do not change any output.
    """
    if not enabled:
        yield
        return
    torch.set_flush_denormal(True)
    try:
        yield
    finally:
        torch.set_flush_denormal(False)


class Winners(NamedTuple):
    """What a sweep gives per pixel, each ``(B,H,W)``."""

    index: torch.Tensor
    """Winner-take-all hypothesis (long)."""
    confidence: torch.Tensor
    """The winner's softmax probability over all hypotheses (the authors' confidence)."""
    offset: torch.Tensor | None
    """Sub-hypothesis offset of ``network.refine`` (None for "none")."""
    window_confidence: torch.Tensor | None
    """Probability of the winner and its two neighbours (None for "none"; :mod:`aarmvs.model.streaming`)."""


def sweep_winners(network: AARMVSNet, features: ViewFeatures, projections: torch.Tensor, depth_values: torch.Tensor,
                  engine: str, dtype: torch.dtype) -> Winners:
    """The sweep's :class:`Winners`: index, the winner's probability, the sub-hypothesis offset and the
    window probability of ``network.refine``.

    ``engine`` is "fused" or "reference" (:func:`choose_engine`); ``network.step_compiler``, when set,
    wraps each sweep's per-hypothesis step. The fused engine on the CPU runs with subnormals flushed.
    """
    with flushed_subnormals(engine == "fused" and projections.device.type == "cpu"):
        return _winners(network, features, projections, depth_values, engine, dtype)


def _winners(network: AARMVSNet, features: ViewFeatures, projections: torch.Tensor, depth_values: torch.Tensor,
             engine: str, dtype: torch.dtype) -> Winners:
    indices, confidences, offsets, windows = [], [], [], []
    for items, sweep in _sweeps(network, features, projections, engine, dtype):
        step = sweep.score if network.step_compiler is None else network.step_compiler(sweep.score)
        accumulator = OnlineSoftmaxArgmax(network.refine, sweep.kernels)
        for d in range(depth_values.shape[1]):
            accumulator.update(step(depth_values[items, d]))
        del sweep, step
        index, confidence = accumulator.result()
        indices.append(index)
        confidences.append(confidence)
        offsets.append(accumulator.offset())
        windows.append(accumulator.window_probability())
    joined = [None if parts[0] is None else torch.cat(parts) for parts in (offsets, windows)]
    return Winners(torch.cat(indices), torch.cat(confidences), *joined)


def warm_up(network: AARMVSNet, dtype: torch.dtype) -> None:
    """Runs a tiny fused sweep on the CPU in ``dtype`` so that the compiled kernels are loaded from numba's
    cache (or compiled) now: before forking worker processes, which then share them; records that they are
    cached (:func:`.kernel_cache.will_compile`)."""
    images = torch.rand(1, 2, 3, 16, 16, generator=torch.Generator().manual_seed(0))
    projections = torch.eye(4).repeat(1, 2, 1, 1)
    projections[0, :, :3, :3] = torch.tensor([[16.0, 0.0, 8.0], [0.0, 16.0, 8.0], [0.0, 0.0, 1.0]])
    projections[0, 1, 0, 3] = -1.6
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=dtype == torch.bfloat16):
        network(images, projections, torch.tensor([[2.0, 3.0]]))
    if resolve_kernels(network.kernels, torch.device("cpu")) is not None:
        record_compiled("bf16" if dtype == torch.bfloat16 else "fp32")
