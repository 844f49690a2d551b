"""The fused inference engine: one hypothesis at a time over preallocated pixel-major buffers.

Without autograd, in float32 or bfloat16. Per hypothesis and source view: the four bilinear corner
rows and weights of the warp (:mod:`.gather`), one ``embedding_bag`` that samples the source and
subtracts the reference, the square, the reweighting (:class:`.fused_modules.FastReweighting`), the
``(1 + w) c`` accumulation straight into the first ConvLSTM cell's input buffer; then the fused
recurrence (:class:`.fused_modules.FusedRecurrence`). ``docs/performance.md`` has the measurements
behind each choice.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
import torch.nn as nn

from aarmvs.geometry.warp import plane_sweep_geometry
from aarmvs.model.engines.compiled import as_array, resolve_kernels
from aarmvs.model.engines.fused_modules import FastReweighting, FusedRecurrence
from aarmvs.model.engines.gather import bilinear_taps, gather_warp, padded_slot, padded_table

#: Views with at most this many cost elements are gathered in one call straight into a fresh tensor
#: (up to 32 MB in float32, which the C allocator reuses without new page faults); bigger views are
#: gathered in blocks of ``GATHER_BLOCK_ELEMENTS`` into one preallocated cost buffer.
WHOLE_VIEW_ELEMENTS = 1 << 23
GATHER_BLOCK_ELEMENTS = 1 << 21
#: Most reference pixels times source views whose sampling taps are computed together (bounds the
#: temporaries of the tap arithmetic: ~25 float32 values per pixel and view).
TAP_GROUP_PIXELS = 1 << 19


class FusedSweep:
    """The fused inference engine for one reference view (one batch item).

    ``view_features(v)`` gives the ``(C,H,W)`` features of view ``v`` (0 = reference), each called once
    and copied into the engine's pixel-major table, so a caller may compute them on the fly;
    ``projections (V,4,4)``. The convolutions run in ``dtype`` (float32 or bfloat16); the arithmetic of
    sampling, costs, their aggregation and the LSTM gates always in float32 (the compiled bf16 sweep
    stores each view's cost once, in bfloat16, for the conv and the sum). :meth:`score` runs one
    hypothesis: the sources are warped one at a time into a reused cost buffer, reweighted,
    accumulated into the first ConvLSTM cell's input buffer, and the fused recurrence is advanced.
    The element-wise work between the convolutions runs as compiled loops on the CPU
    (:mod:`.numba_kernels`, chosen by ``kernels``: :data:`.compiled.KERNELS`), else as eager tensor operations (whose
    gather works in pixel blocks on big views).
    """

    def __init__(self, omega: nn.Module | None, regularization: nn.Module, view_features: Callable[[int], torch.Tensor],
                 projections: torch.Tensor, dtype: torch.dtype, kernels: str = "auto") -> None:
        reference = view_features(0)
        self.kernels = resolve_kernels(kernels, reference.device)
        (channels, height, width), device = reference.shape, reference.device
        self.sources, self.height, self.width = projections.shape[0] - 1, height, width
        self.geometry = plane_sweep_geometry(
            projections[1:], projections[:1].expand(self.sources, 4, 4), height, width, dtype=torch.float32
        )
        precise, pixels = torch.float32, height * width
        # One table: the padded sources, then the reference pixels. Each output row gathers the four
        # bilinear corners of its source and, as a fifth tap with weight -1, its reference pixel: the
        # warp and the feature difference in one pass.
        self.table = padded_table(self.sources, channels, height, width, pixels, precise, device)
        self.table[-pixels:].view(height, width, channels).copy_(reference.permute(1, 2, 0))
        del reference
        for view in range(1, self.sources + 1):
            padded_slot(self.table, view - 1, height, width).copy_(view_features(view).permute(1, 2, 0))
        self.dtype = dtype
        self.reweighting = None if omega is None else FastReweighting(omega, dtype, device, self.kernels)
        self.recurrence = FusedRecurrence(regularization, height, width, dtype, device, self.kernels)
        if self.kernels is not None:  # compiled loops: one pass per view into reused buffers
            # In the convolution dtype: a bfloat16 conv reads it as it is, and the views' sum reads it too.
            self.cost = torch.empty(pixels, channels, dtype=dtype, device=device)
            # The running sum over the views: in float32 the first cell's buffer itself (its first C columns),
            # which the last view's accumulation turns into minus the mean in place.
            in_buffer = dtype == precise and self.reweighting is not None
            self.total = self.recurrence.cells[0].buffer if in_buffer else torch.empty(pixels, channels, dtype=precise,
                                                                                       device=device)
            self.rays, self.trans = self.geometry.rays.numpy(), self.geometry.trans[:, :, 0].contiguous().numpy()
            self.first_row = np.empty(pixels, np.int64)
            self.tap_weights = np.empty((4, pixels), np.float32)
            return
        # Taps of a group of views at a time (all of them at small sizes, one at a time when big).
        self.group = max(1, min(self.sources, TAP_GROUP_PIXELS // pixels))
        self.index = torch.empty(self.group, pixels, 5, dtype=torch.int32, device=device)
        self.index[..., 4] = torch.arange(pixels, device=device) + (self.table.shape[0] - pixels)
        self.weight = torch.empty(self.group, pixels, 5, dtype=precise, device=device)
        self.weight[..., 4] = -1.0
        self.whole_view = pixels * channels <= WHOLE_VIEW_ELEMENTS
        self.cost = None if self.whole_view else torch.empty(pixels, channels, dtype=precise, device=device)
        # bfloat16 convolutions: the views' costs are summed in float32, then rounded once.
        self.total = None if dtype == precise else torch.empty(pixels, channels, dtype=precise, device=device)
        self.block = max(1, GATHER_BLOCK_ELEMENTS // channels)

    def _view_cost(self, view: int, depth: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """Squared difference ``(H*W, C)`` float32 of one warped source and the reference at ``depth``, and
        the same in the convolution dtype when that is not float32 (else ``None``)."""
        if self.kernels is not None:
            slot_rows = view * (self.height + 2) * (self.width + 2)
            self.kernels.bilinear_taps(self.rays[view], self.trans[view], depth.reshape(-1).numpy(), self.width, self.height,
                                       slot_rows, self.first_row, self.tap_weights)
            self.kernels.gathered_cost(self.table.numpy(), self.first_row, self.tap_weights, self.width + 2,
                                       self.table.shape[0] - self.height * self.width, as_array(self.cost))
            return self.cost, None if self.dtype == torch.float32 else self.cost
        cost = self._gathered_cost(view, depth)
        return cost, None if self.dtype == torch.float32 else cost.to(self.dtype)

    def _gathered_cost(self, view: int, depth: torch.Tensor) -> torch.Tensor:
        """The eager form of :meth:`_view_cost`: bilinear taps, then ``embedding_bag``."""
        slot = view % self.group
        if slot == 0:  # the taps of the next group of views
            stop = min(view + self.group, self.sources)
            taps = (self.index[: stop - view, :, :4], self.weight[: stop - view, :, :4])
            bilinear_taps(self.geometry.views(view, stop), depth.expand(stop - view, *depth.shape), taps, view)
        index, weight = self.index[slot], self.weight[slot]
        if self.whole_view:
            return gather_warp(self.table, index, weight).square_()
        for start in range(0, index.shape[0], self.block):
            rows = slice(start, start + self.block)
            self.cost[rows] = gather_warp(self.table, index[rows], weight[rows]).square_()
        return self.cost

    def score(self, depth: torch.Tensor) -> torch.Tensor:
        """Score ``(1, H, W)`` of the next hypothesis at reference depth ``(1,)`` or ``(1, H, W)``."""
        depth = depth[0]
        target = self.recurrence.cost_input  # minus the mean over the views goes here
        total = target if self.total is None else self.total
        for view in range(self.sources):
            cost, cost_low = self._view_cost(view, depth)
            if self.reweighting is None:
                total.copy_(cost) if view == 0 else total.add_(cost)
                continue
            # The compiled kernels write the mean of the last view straight into the first cell's buffer.
            last = self.kernels is not None and view == self.sources - 1
            mean_into = (self.recurrence.cells[0].buffer, self.sources) if last else None
            self.reweighting.accumulate(cost, cost_low, total, view == 0, self.height, self.width, mean_into)
        if self.kernels is None:
            torch.div(total, -self.sources, out=target)
        elif self.reweighting is None:
            self.kernels.mean_cost_into(total.numpy(), np.float32(-self.sources), as_array(self.recurrence.cells[0].buffer))
        return self.recurrence.step()[None]
