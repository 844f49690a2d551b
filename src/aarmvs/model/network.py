"""AA-RMVSNet: features with intra-view AA, plane sweep, inter-view AA, recurrent regularisation.

Inference streams over the hypotheses, so memory is O(H*W) for any number of hypotheses ``D``; the
sweep itself is computed by one of the engines of :mod:`aarmvs.model.engines` (fused by default
without autograd, the module-by-module reference engine otherwise), as the caller's
:class:`~aarmvs.model.inference.InferenceSettings` say (engine, kernels, refinement, dtype, step
compiler; passed to every inference entry point, never stored on the module). Training (:meth:`AARMVSNet.log_probabilities`) keeps the ``D`` score slices
for the log-softmax.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Sequence

import torch
import torch.nn as nn

from aarmvs.errors import AarmvsError
from aarmvs.model.aggregation import ViewReweighting
from aarmvs.model.network_config import NetworkConfig
from aarmvs.model.engines.reference import ReferenceSweep
from aarmvs.model.features import FeatureNet
from aarmvs.model.inference import InferenceSettings, SweepModules, ViewFeatures, sweep_winners
from aarmvs.model.regularization import RecurrentRegularization
from aarmvs.model.streaming import depth_at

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

    def _infer(self, features: ViewFeatures, dtype: torch.dtype, projections: torch.Tensor, depth_values: torch.Tensor,
               settings: InferenceSettings) -> dict[str, torch.Tensor]:
        """The one inference entry: streams the sweep -> ``dict(depth, confidence, index)``, with
        ``window_confidence`` where ``settings.refine`` gives one."""
        modules = SweepModules(self.omega, self.cost_regularization)
        winners = sweep_winners(modules, features, projections, depth_values, settings, dtype)
        out = {"depth": depth_at(depth_values, winners.index, winners.offset), "confidence": winners.confidence,
               "index": winners.index}
        if winners.window_confidence is not None:
            out["window_confidence"] = winners.window_confidence
        return out

    def infer_from_features(
        self, features: torch.Tensor, projections: torch.Tensor, depth_values: torch.Tensor,
        settings: InferenceSettings = InferenceSettings(),
    ) -> dict[str, torch.Tensor]:
        """Streaming winner-take-all from features ``(B,V,C,H,W)``: ``dict(depth, confidence, index)``, each ``(B,H,W)``.

        ``settings`` pick the engine (:data:`aarmvs.model.inference.ENGINES`: all give the same outputs
        up to floating-point rounding), its kernels, the refinement and the dtype (default: the features').
        """
        check_inputs(features, projections, depth_values)
        with self._inference_context():
            per_view = ViewFeatures(features.shape[0], features.shape[1], lambda item, view: features[item, view])
            return self._infer(per_view, settings.dtype_for(features.dtype), projections, depth_values, settings)

    def infer_from_view_features(
        self, view_features: Sequence[torch.Tensor], projections: torch.Tensor, depth_values: torch.Tensor,
        settings: InferenceSettings = InferenceSettings(),
    ) -> dict[str, torch.Tensor]:
        """:meth:`infer_from_features` for one reference view with per-view features ``(C,H,W)``
        (reference first), as the pipeline's feature cache holds them; ``projections (1,V,4,4)``,
        ``depth_values (1,D)`` or ``(1,D,H,W)``. The fused engine copies each view once into its
        table, so no stacked ``(1,V,C,H,W)`` copy is made."""
        first = view_features[0]
        check_inputs(first[None, None].expand(1, len(view_features), *first.shape), projections, depth_values)
        with self._inference_context():
            per_view = ViewFeatures(1, len(view_features), lambda item, view: view_features[view])
            return self._infer(per_view, settings.dtype_for(first.dtype), projections, depth_values, settings)

    def forward(
        self, images: torch.Tensor, projections: torch.Tensor, depth_values: torch.Tensor,
        settings: InferenceSettings = InferenceSettings(),
    ) -> dict[str, torch.Tensor]:
        """``images (B,V,3,H,W)`` (reference first), ``projections (B,V,4,4)`` world-to-pixel at the input
        resolution, ``depth_values (B,D)`` or ``(B,D,H,W)`` -> ``dict(depth, confidence, index)``.

        Without autograd each image's features are computed when the engine asks for them (the fused
        engine copies them straight into its table: no second copy of all of them). The encoder runs
        under :meth:`InferenceSettings.autocast` (bfloat16 autocast for a bfloat16 ``settings.dtype``)."""
        check_inputs(images, projections, depth_values)
        dtype = settings.dtype_for(images.dtype)
        with self._inference_context():
            features = ViewFeatures(images.shape[0], images.shape[1], self._encoder(images, settings, dtype))
            return self._infer(features, dtype, projections, depth_values, settings)

    def _encoder(self, images: torch.Tensor, settings: InferenceSettings,
                 dtype: torch.dtype) -> Callable[[int, int], torch.Tensor]:
        """``(item, view) -> (C, H, W)`` features of one image, in the settings' autocast."""

        def view_features(item: int, view: int) -> torch.Tensor:
            with settings.autocast(images.device.type, dtype):
                return self.feature(images[item, view][None])[0]

        return view_features

    def log_probabilities(
        self, images: torch.Tensor, projections: torch.Tensor, depth_values: torch.Tensor
    ) -> torch.Tensor:
        """Training forward: ``(B,D,H,W)`` log-softmax over the hypotheses (float32), reference engine."""
        check_inputs(images, projections, depth_values)
        sweep = ReferenceSweep(self.omega, self.cost_regularization, self.extract_features(images), projections)
        scores = torch.stack([sweep.score(depth_values[:, d]) for d in range(depth_values.shape[1])], dim=1)
        return torch.log_softmax(scores.float(), dim=1)
