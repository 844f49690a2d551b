"""How inference runs: one frozen :class:`InferenceSettings`, and the sweep driver that follows it.

The settings (engine, the fused engine's kernels, sub-hypothesis refinement, the network dtype, an
optional compiler for the per-hypothesis step) are made once, checked when made, and passed down
explicitly: the network's inference entry points take them, the driver hands the engines the modules
they need (the reweighting net and the recurrent regulariser). Nothing is read off the network or
recovered from an ambient autocast state; a ``bfloat16`` dtype switches autocast on for the encoder
(and the reference engine) here, the fused engine runs its own dtypes.

:func:`sweep_winners` streams each engine's score slices (:mod:`aarmvs.model.engines`) through the
online softmax (:mod:`aarmvs.model.streaming`), so memory is O(H*W) for any number of hypotheses;
:func:`choose_engine` decides the engine once per call.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Literal, NamedTuple, get_args

import torch
import torch.nn as nn

from aarmvs.errors import AarmvsError
from aarmvs.model.network_config import Refinement
from aarmvs.model.engines.compiled import KERNELS
from aarmvs.model.engines.fused import FusedSweep
from aarmvs.model.engines.reference import ReferenceSweep
from aarmvs.model.streaming import REFINEMENTS, OnlineSoftmaxArgmax

Engine = Literal["auto", "fused", "reference"]
#: ``engine`` values: "fused", "reference", or "auto" (fused whenever it applies).
ENGINES: tuple[str, ...] = get_args(Engine)
#: Network dtypes the engines run: float32, bfloat16 (fused or reference with autocast), float64 (reference).
DTYPES = (torch.float32, torch.bfloat16, torch.float64)
#: A callable wrapping each sweep's per-hypothesis step, e.g. ``functools.partial(torch.compile, dynamic=False)``.
StepCompiler = Callable[[Callable[[torch.Tensor], torch.Tensor]], Callable[[torch.Tensor], torch.Tensor]]


@dataclass(frozen=True)
class InferenceSettings:
    """Everything that decides how the network's inference runs (not what it computes: every choice
    gives the same outputs up to floating-point rounding, except ``refine`` and ``dtype``)."""

    engine: Engine = "auto"
    """``fused`` (pixel-major buffers; no autograd, float32 or bfloat16), ``reference`` (module by
    module), or ``auto``: fused whenever it applies."""
    kernels: str = "auto"
    """The fused engine's element-wise backend (:data:`aarmvs.model.engines.compiled.KERNELS`)."""
    refine: Refinement = "none"
    """Sub-hypothesis refinement (:mod:`aarmvs.model.streaming`); ``none`` is the authors' winner-take-all."""
    dtype: torch.dtype | None = None
    """The network dtype, resolved (``torch.float32``, ``torch.bfloat16`` or ``torch.float64``);
    ``None``: the dtype of the inputs."""
    compiler: StepCompiler | None = None
    """Applied to each sweep's per-hypothesis step; ``None`` runs it eagerly."""

    def __post_init__(self) -> None:
        if self.engine not in ENGINES:
            raise AarmvsError(f"inference engine must be one of {', '.join(ENGINES)}, got {self.engine!r}")
        if self.kernels not in KERNELS:
            raise AarmvsError(f"fused engine kernels must be one of {', '.join(KERNELS)}, got {self.kernels!r}")
        if self.refine not in REFINEMENTS:
            raise AarmvsError(f"refine must be one of {', '.join(REFINEMENTS)}, got {self.refine!r}")
        if self.dtype is not None and self.dtype not in DTYPES:
            raise AarmvsError(f"network dtype must be float32, bfloat16 or float64, got {self.dtype}")

    def dtype_for(self, inputs: torch.dtype) -> torch.dtype:
        """The network dtype for inputs of dtype ``inputs``."""
        return inputs if self.dtype is None else self.dtype

    def autocast(self, device_type: str, dtype: torch.dtype) -> contextlib.AbstractContextManager:
        """bfloat16 autocast when ``dtype`` is bfloat16, else autocast off (whatever the caller set)."""
        return torch.autocast(device_type, dtype=torch.bfloat16, enabled=dtype == torch.bfloat16)


def choose_engine(engine: Engine, dtype: torch.dtype) -> str:
    """"fused" or "reference" for the requested ``engine`` and network dtype; raises when fused cannot run."""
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


@dataclass(frozen=True)
class SweepModules:
    """The network modules the engines run: the reweighting net (None without inter-view AA) and the
    recurrent regulariser."""

    omega: nn.Module | None
    regularization: nn.Module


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
    """Sub-hypothesis offset of ``settings.refine`` (None for "none")."""
    window_confidence: torch.Tensor | None
    """Probability of the winner and its two neighbours (None for "none"; :mod:`aarmvs.model.streaming`)."""


def sweep_winners(modules: SweepModules, features: ViewFeatures, projections: torch.Tensor,
                  depth_values: torch.Tensor, settings: InferenceSettings,
                  dtype: torch.dtype) -> Winners:
    """The sweep's :class:`Winners`: index, the winner's probability, the sub-hypothesis offset and the
    window probability of ``settings.refine``.

    The engine is chosen here, once (:func:`choose_engine`); ``settings.compiler``, when set, wraps
    each sweep's per-hypothesis step. The fused engine runs its own dtypes with autocast off and, on
    the CPU, with subnormals flushed; the reference engine runs under :meth:`InferenceSettings.autocast`.
    """
    engine = choose_engine(settings.engine, dtype)
    device_type = projections.device.type
    if engine == "fused":
        context = contextlib.ExitStack()
        context.enter_context(torch.autocast(device_type, enabled=False))
        context.enter_context(flushed_subnormals(device_type == "cpu"))
    else:
        context = settings.autocast(device_type, dtype)
    with context:
        return _winners(modules, features, projections, depth_values, settings, engine, dtype)


def _sweeps(modules: SweepModules, features: ViewFeatures, projections: torch.Tensor, settings: InferenceSettings,
            engine: str, dtype: torch.dtype) -> Iterator[tuple[slice, FusedSweep | ReferenceSweep]]:
    """``(batch items, sweep)`` pairs; the fused engine takes one item at a time, built only when reached."""
    if engine == "reference":
        yield slice(None), ReferenceSweep(modules.omega, modules.regularization, features.stacked(), projections)
        return
    for item in range(features.batch):
        yield slice(item, item + 1), FusedSweep(modules.omega, modules.regularization,
                                                lambda view: features.get(item, view), projections[item].float(),
                                                dtype, settings.kernels)


def _winners(modules: SweepModules, features: ViewFeatures, projections: torch.Tensor, depth_values: torch.Tensor,
             settings: InferenceSettings, engine: str,
             dtype: torch.dtype) -> Winners:
    indices, confidences, offsets, windows = [], [], [], []
    for items, sweep in _sweeps(modules, features, projections, settings, engine, dtype):
        step = sweep.score if settings.compiler is None else settings.compiler(sweep.score)
        accumulator = OnlineSoftmaxArgmax(settings.refine, sweep.kernels)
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
