"""AA-RMVSNet: features with intra-view AA, plane sweep, inter-view AA, recurrent regularisation.

Inference streams over the hypotheses: per depth, all ``N-1`` source feature maps are warped in one
``grid_sample``, their costs reweighted in one batched call, the recurrent stack advanced once and an
online softmax updated, so memory is O(H*W) for any number of hypotheses ``D``. Training
(:meth:`AARMVSNet.log_probabilities`) keeps the ``D`` score slices for the log-softmax.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import torch
import torch.nn as nn

from aarmvs.errors import AarmvsError
from aarmvs.geometry.warp import SweepGeometry, plane_sweep_geometry, warp_with_geometry
from aarmvs.model.aggregation import ViewReweighting, aggregate_costs, matching_costs
from aarmvs.model.config import NetworkConfig
from aarmvs.model.features import FeatureNet
from aarmvs.model.regularization import CellState, RecurrentRegularization
from aarmvs.model.streaming import OnlineSoftmaxArgmax

# The two max-pools and transposed convs of the regulariser need H and W divisible by 4.
SIZE_MULTIPLE = 4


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


class AARMVSNet(nn.Module):
    """The network. Submodules ``feature``, ``omega`` (absent without inter-view AA), ``cost_regularization``."""

    def __init__(self, config: NetworkConfig | None = None) -> None:
        super().__init__()
        self.config = (config or NetworkConfig()).validate()
        self.feature = FeatureNet(self.config)
        self.omega = ViewReweighting() if self.config.inter_view_aa else None
        self.cost_regularization = RecurrentRegularization()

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
        for d in range(depth_values.shape[1]):
            score, states = self.hypothesis_step(sweep, depth_values[:, d], states)
            yield score

    def infer_from_features(
        self, features: torch.Tensor, projections: torch.Tensor, depth_values: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """Streaming winner-take-all: ``dict(depth, confidence, index)``, each ``(B,H,W)``."""
        check_inputs(features, projections, depth_values)
        with self._inference_context():
            accumulator = OnlineSoftmaxArgmax()
            for score in self._scores(features, projections, depth_values):
                accumulator.update(score)
            index, confidence = accumulator.result()
            depth = _select_depth(depth_values, index)
        return {"depth": depth, "confidence": confidence, "index": index}

    def forward(
        self, images: torch.Tensor, projections: torch.Tensor, depth_values: torch.Tensor
    ) -> dict[str, torch.Tensor]:
        """``images (B,V,3,H,W)`` (reference first), ``projections (B,V,4,4)`` world-to-pixel at the input
        resolution, ``depth_values (B,D)`` or ``(B,D,H,W)`` -> ``dict(depth, confidence, index)``."""
        check_inputs(images, projections, depth_values)
        with self._inference_context():
            features = self.extract_features(images)
        return self.infer_from_features(features, projections, depth_values)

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


def _select_depth(depth_values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """The hypothesis depth at each pixel's index ``(B,H,W)``."""
    if depth_values.dim() == 2:
        return torch.gather(depth_values, 1, index.flatten(1)).view_as(index).to(depth_values.dtype)
    return torch.gather(depth_values, 1, index.unsqueeze(1)).squeeze(1)
