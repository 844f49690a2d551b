"""AA-RMVSNet: features with intra-view AA, plane sweep, inter-view AA, recurrent regularisation.

Inference streams over the hypotheses, so memory is O(H*W) for any number of hypotheses ``D``. Two
engines compute the same thing (``docs/performance.md``):

- "reference" (training, float64, ``engine="reference"``): module by module; per depth all ``N-1``
  source feature maps are warped in one ``grid_sample``, their costs reweighted in one batched call,
  the recurrent stack advanced once and an online softmax updated.
- "fused" (:class:`FusedSweep`, the default without autograd in float32/bfloat16): pixel-major
  buffers, a gather warp that also subtracts the reference, per-view accumulation straight into the
  first ConvLSTM buffer, fused in-place gates.

Training (:meth:`AARMVSNet.log_probabilities`) keeps the ``D`` score slices for the log-softmax.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Sequence

import torch
import torch.nn as nn

from aarmvs.errors import AarmvsError
from aarmvs.geometry.warp import (
    SweepGeometry,
    bilinear_taps,
    gather_warp,
    padded_slot,
    padded_table,
    plane_sweep_geometry,
    warp_with_geometry,
)
from aarmvs.model.aggregation import FastReweighting, ViewReweighting, aggregate_costs, matching_costs
from aarmvs.model.config import NetworkConfig
from aarmvs.model.features import FeatureNet
from aarmvs.model.regularization import CellState, FusedRecurrence, RecurrentRegularization
from aarmvs.model.streaming import OnlineSoftmaxArgmax, depth_at

# The two max-pools and transposed convs of the regulariser need H and W divisible by 4.
SIZE_MULTIPLE = 4
#: Inference engines: "fused" (pixel-major buffers, gather warp, in-place gates; no autograd, float32
#: or bfloat16), "reference" (the module-by-module path that training uses), "auto" (fused when it applies).
ENGINES = ("auto", "fused", "reference")
#: Views with at most this many cost elements are gathered in one call straight into a fresh tensor
#: (up to 32 MB in float32, which the C allocator reuses without new page faults); bigger views are
#: gathered in blocks of ``GATHER_BLOCK_ELEMENTS`` into one preallocated cost buffer.
WHOLE_VIEW_ELEMENTS = 1 << 23
GATHER_BLOCK_ELEMENTS = 1 << 21
#: Most reference pixels times source views whose sampling taps are computed together (bounds the
#: temporaries of the tap arithmetic: ~25 float32 values per pixel and view).
TAP_GROUP_PIXELS = 1 << 19


def check_inputs(images_or_features: torch.Tensor, projections: torch.Tensor, depth_values: torch.Tensor) -> None:
    """Raises :class:`AarmvsError` unless the shapes fit ``(B,V>=2,C,H,W)``, ``(B,V,4,4)``, ``(B,D[,H,W])``."""
    if images_or_features.dim() != 5 or images_or_features.shape[1] < 2:
        raise AarmvsError(
            f"network input must be (B, V>=2, C, H, W) with the reference first, got {tuple(images_or_features.shape)}"
        )
    batch, views, _, height, width = images_or_features.shape
    if height % SIZE_MULTIPLE or width % SIZE_MULTIPLE:
        raise AarmvsError(f"network input size {width}x{height} must be a multiple of {SIZE_MULTIPLE} in both directions")
    if tuple(projections.shape) != (batch, views, 4, 4):
        raise AarmvsError(f"projections must be ({batch}, {views}, 4, 4), got {tuple(projections.shape)}")
    if depth_values.dim() not in (2, 4) or depth_values.shape[0] != batch or depth_values.shape[1] < 1:
        raise AarmvsError(f"depth_values must be (B, D) or (B, D, H, W) with B={batch}, got {tuple(depth_values.shape)}")
    if depth_values.dim() == 4 and tuple(depth_values.shape[2:]) != (height, width):
        raise AarmvsError(f"per-pixel depth_values must be ({batch}, D, {height}, {width}), got {tuple(depth_values.shape)}")


class PlaneSweep:
    """Everything a hypothesis step needs: reference features, stacked sources and their geometry.

    Built once per reference view from features ``(B,V,C,H,W)`` and projections ``(B,V,4,4)``.
    """

    def __init__(self, features: torch.Tensor, projections: torch.Tensor) -> None:
        batch, views, channels, height, width = features.shape
        self.batch, self.sources = batch, views - 1
        # Sampling in at least float32 (also under bf16 autocast), float64 for a double model; the
        # sources are converted once here rather than at every hypothesis.
        dtype = torch.promote_types(features.dtype, torch.float32)
        self.reference = features[:, 0]
        self.source_features = features[:, 1:].reshape(batch * self.sources, channels, height, width).to(dtype)
        ref_proj = projections[:, :1].expand(batch, self.sources, 4, 4).reshape(-1, 4, 4)
        src_proj = projections[:, 1:].reshape(-1, 4, 4)
        self.geometry: SweepGeometry = plane_sweep_geometry(src_proj, ref_proj, height, width, dtype=dtype)

    def costs(self, depth: torch.Tensor) -> torch.Tensor:
        """Per-view costs ``(B, N-1, C, H, W)`` at reference depth ``(B,)`` or ``(B,H,W)``."""
        depth = depth.repeat_interleave(self.sources, dim=0)
        warped = warp_with_geometry(self.source_features, self.geometry, depth)
        return matching_costs(self.reference, warped.view(self.batch, self.sources, *warped.shape[1:]))


class FusedSweep:
    """The fused inference engine for one reference view (one batch item), see :data:`ENGINES`.

    ``view_features(v)`` gives the ``(C,H,W)`` features of view ``v`` (0 = reference), each called once
    and copied into the engine's pixel-major table, so a caller may compute them on the fly;
    ``projections (V,4,4)``. The convolutions run in ``dtype`` (float32 or bfloat16); sampling,
    costs, their aggregation and the LSTM gates always in float32. :meth:`score` runs one
    hypothesis: the sources are warped one at a time (in pixel blocks) into a reused cost buffer,
    reweighted, accumulated straight into the first ConvLSTM cell's input buffer, and the fused
    recurrence is advanced.
    """

    def __init__(self, network: "AARMVSNet", view_features: Callable[[int], torch.Tensor], projections: torch.Tensor,
                 dtype: torch.dtype) -> None:
        reference = view_features(0)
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
        self.dtype = dtype
        self.block = max(1, GATHER_BLOCK_ELEMENTS // channels)
        self.reweighting = None if network.omega is None else FastReweighting(network.omega, dtype, device)
        self.recurrence = FusedRecurrence(network.cost_regularization, height, width, dtype, device)
        if network.step_compiler is not None:
            self.score = network.step_compiler(self.score)

    def _view_cost(self, view: int, depth: torch.Tensor) -> torch.Tensor:
        """Squared difference ``(H*W, C)`` of one warped source and the reference at ``depth``."""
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
        """Score ``(H, W)`` of the next hypothesis at reference depth ``()`` or ``(H, W)``."""
        target = self.recurrence.cost_input
        total = target if self.total is None else self.total
        for view in range(self.sources):
            cost = self._view_cost(view, depth)
            if self.reweighting is None:
                total.copy_(cost) if view == 0 else total.add_(cost)
                continue
            factor = self.reweighting.weights(cost.to(self.dtype), self.height, self.width).add_(1.0)
            torch.mul(factor, cost, out=total) if view == 0 else total.addcmul_(factor, cost)
        # The regulariser's input is minus the mean over the views.
        torch.div(total, -self.sources, out=target)
        return self.recurrence.step()


def engine_dtype(features: torch.Tensor) -> torch.dtype:
    """bfloat16 under CPU/CUDA bfloat16 autocast or for bfloat16 features, else the features' dtype."""
    device_type = features.device.type
    if torch.is_autocast_enabled(device_type) and torch.get_autocast_dtype(device_type) == torch.bfloat16:
        return torch.bfloat16
    return features.dtype


class AARMVSNet(nn.Module):
    """The network. Submodules ``feature``, ``omega`` (absent without inter-view AA), ``cost_regularization``."""

    def __init__(self, config: NetworkConfig | None = None) -> None:
        super().__init__()
        self.config = (config or NetworkConfig()).validate()
        self.feature = FeatureNet(self.config)
        self.omega = ViewReweighting() if self.config.inter_view_aa else None
        self.cost_regularization = RecurrentRegularization()
        #: Optional callable applied to the per-hypothesis step of inference (e.g.
        #: ``functools.partial(torch.compile, dynamic=False)``); ``None`` runs it eagerly.
        self.step_compiler = None
        #: Sub-hypothesis refinement of inference (``aarmvs.model.streaming``); "none" is the authors'.
        self.refine = "none"

    def _inference_context(self) -> contextlib.AbstractContextManager:
        return contextlib.nullcontext() if self.training else torch.no_grad()

    def extract_features(self, images: torch.Tensor) -> torch.Tensor:
        """``(B,V,3,H,W)`` -> ``(B,V,32,H,W)`` (the same encoder for every view).

        Without autograd the images go through one at a time, which bounds the peak memory.
        """
        batch, views = images.shape[:2]
        flat = images.flatten(0, 1)
        if torch.is_grad_enabled():
            features = self.feature(flat)
        else:
            features = torch.cat([self.feature(image[None]) for image in flat])
        return features.view(batch, views, *features.shape[1:])

    def hypothesis_step(
        self, sweep: PlaneSweep, depth: torch.Tensor, states: list[CellState] | None
    ) -> tuple[torch.Tensor, list[CellState]]:
        """One hypothesis: warp, cost, inter-view AA, one recurrent step -> ``(score (B,H,W), states)``.

        ``depth`` is ``(B,)`` or ``(B,H,W)``; ``states=None`` for the first hypothesis.
        """
        cost = aggregate_costs(sweep.costs(depth), self.omega)
        return self.cost_regularization(cost, states)

    def _scores(self, features: torch.Tensor, projections: torch.Tensor, depth_values: torch.Tensor) -> Iterator[torch.Tensor]:
        """Yields the score slice ``(B,H,W)`` of each hypothesis in order."""
        sweep = PlaneSweep(features, projections)
        states = None
        step = self.hypothesis_step
        if self.step_compiler is not None and not torch.is_grad_enabled():
            step = self.step_compiler(step)
        for d in range(depth_values.shape[1]):
            score, states = step(sweep, depth_values[:, d], states)
            yield score

    def _fused_applies(self, features: torch.Tensor, engine: str) -> bool:
        if engine not in ENGINES:
            raise AarmvsError(f"inference engine must be one of {', '.join(ENGINES)}, got {engine!r}")
        usable = not torch.is_grad_enabled() and engine_dtype(features) in (torch.float32, torch.bfloat16)
        if engine == "fused" and not usable:
            raise AarmvsError("the fused inference engine needs no autograd and float32 or bfloat16 features")
        return usable and engine != "reference"

    def _fused_index_and_confidence(
        self, view_features: Callable[[int, int], torch.Tensor], dtype: torch.dtype, projections: torch.Tensor,
        depth_values: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """The fused engine, one batch item at a time; ``view_features(item, view) -> (C,H,W)``."""
        indices, confidences, offsets = [], [], []
        with torch.autocast(projections.device.type, enabled=False):
            for item in range(projections.shape[0]):
                sweep = FusedSweep(self, lambda view: view_features(item, view), projections[item].float(), dtype)
                accumulator = OnlineSoftmaxArgmax(self.refine)
                for depth in depth_values[item]:
                    accumulator.update(sweep.score(depth))
                del sweep
                index, confidence = accumulator.result()
                indices.append(index)
                confidences.append(confidence)
                offsets.append(accumulator.offset())
        return torch.stack(indices), torch.stack(confidences), None if offsets[0] is None else torch.stack(offsets)

    def infer_from_features(
        self, features: torch.Tensor, projections: torch.Tensor, depth_values: torch.Tensor, *, engine: str = "auto"
    ) -> dict[str, torch.Tensor]:
        """Streaming winner-take-all: ``dict(depth, confidence, index)``, each ``(B,H,W)``.

        ``engine`` picks the implementation (:data:`ENGINES`); both give the same outputs up to
        floating-point rounding.
        """
        check_inputs(features, projections, depth_values)
        with self._inference_context():
            if self._fused_applies(features, engine):
                index, confidence, offset = self._fused_index_and_confidence(
                    lambda item, view: features[item, view], engine_dtype(features), projections, depth_values
                )
            else:
                accumulator = OnlineSoftmaxArgmax(self.refine)
                for score in self._scores(features, projections, depth_values):
                    accumulator.update(score)
                (index, confidence), offset = accumulator.result(), accumulator.offset()
            depth = depth_at(depth_values, index, offset)
        return {"depth": depth, "confidence": confidence, "index": index}

    def infer_from_view_features(
        self, view_features: Sequence[torch.Tensor], projections: torch.Tensor, depth_values: torch.Tensor,
        *, engine: str = "auto",
    ) -> dict[str, torch.Tensor]:
        """:meth:`infer_from_features` for one reference view with per-view features ``(C,H,W)``
        (reference first), e.g. straight from a per-scene feature cache; ``projections (1,V,4,4)``,
        ``depth_values (1,D)`` or ``(1,D,H,W)``. The fused engine copies each view once into its
        table, so no stacked ``(1,V,C,H,W)`` copy is made."""
        probe = view_features[0][None, None].expand(1, len(view_features), *view_features[0].shape)
        check_inputs(probe, projections, depth_values)
        with self._inference_context():
            if not self._fused_applies(probe, engine):
                return self.infer_from_features(torch.stack(list(view_features))[None], projections, depth_values, engine=engine)
            index, confidence, offset = self._fused_index_and_confidence(
                lambda item, view: view_features[view], engine_dtype(probe), projections, depth_values
            )
            return {"depth": depth_at(depth_values, index, offset), "confidence": confidence, "index": index}

    def forward(
        self, images: torch.Tensor, projections: torch.Tensor, depth_values: torch.Tensor, *, engine: str = "auto"
    ) -> dict[str, torch.Tensor]:
        """``images (B,V,3,H,W)`` (reference first), ``projections (B,V,4,4)`` world-to-pixel at the input
        resolution, ``depth_values (B,D)`` or ``(B,D,H,W)`` -> ``dict(depth, confidence, index)``."""
        check_inputs(images, projections, depth_values)
        if self._fused_applies(images, engine):
            # Each image's features go straight into the engine's table: no second copy of all of them.
            dtype = engine_dtype(images)

            def view_features(item: int, view: int) -> torch.Tensor:
                # The engine turns autocast off around itself; the encoder keeps the caller's autocast.
                with torch.autocast(images.device.type, dtype=torch.bfloat16, enabled=dtype == torch.bfloat16):
                    return self.feature(images[item, view][None])[0]

            with torch.no_grad():
                index, confidence, offset = self._fused_index_and_confidence(view_features, dtype, projections, depth_values)
                return {"depth": depth_at(depth_values, index, offset), "confidence": confidence, "index": index}
        with self._inference_context():
            features = self.extract_features(images)
        return self.infer_from_features(features, projections, depth_values, engine=engine)

    def log_probabilities(
        self, images: torch.Tensor, projections: torch.Tensor, depth_values: torch.Tensor
    ) -> torch.Tensor:
        """Training forward: ``(B,D,H,W)`` log-softmax over the hypotheses (float32)."""
        check_inputs(images, projections, depth_values)
        features = self.extract_features(images)
        scores = torch.stack(list(self._scores(features, projections, depth_values)), dim=1)
        return torch.log_softmax(scores.float(), dim=1)


# Former private names, kept for callers that used them.
_Sweep = PlaneSweep
_check_inputs = check_inputs
