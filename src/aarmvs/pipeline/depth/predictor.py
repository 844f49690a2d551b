"""The network with its feature cache: depth and confidence for one view set at a time.

:func:`build_predictor` loads the weights and makes the run's :class:`~aarmvs.model.inference.InferenceSettings`
once from the validated :class:`~aarmvs.pipeline.depth.options.DepthOptions` (engine, kernels,
refinement, the dtype with ``auto`` resolved for the device); every view, in-line or in a worker,
runs with those.
"""

from __future__ import annotations

from collections import OrderedDict
from typing import Sequence

import numpy as np
import torch

from aarmvs.device import resolve_device
from aarmvs.model.engines.compiled import resolve_kernels
from aarmvs.model.engines.kernel_cache import record_compiled, will_compile
from aarmvs.model.engines.kernel_compile import compile_kernels
from aarmvs.model.inference import InferenceSettings
from aarmvs.model.network import AARMVSNet
from aarmvs.model.weights import load_network
from aarmvs.pipeline.depth.options import DepthOptions
from aarmvs.pipeline.depth.prepare import PreparedView

#: The network dtypes of ``--dtype`` once resolved.
TORCH_DTYPES = {"fp32": torch.float32, "bf16": torch.bfloat16}


class FeatureCache:
    """Per-image features, least recently used first out, within a memory budget in bytes."""

    def __init__(self, budget_bytes: int) -> None:
        self.budget_bytes = budget_bytes
        self._items: OrderedDict[int, torch.Tensor] = OrderedDict()
        self._bytes = 0
        self.hits = 0
        self.misses = 0

    def get(self, view_id: int) -> torch.Tensor | None:
        features = self._items.get(view_id)
        if features is None:
            self.misses += 1
            return None
        self.hits += 1
        self._items.move_to_end(view_id)
        return features

    def put(self, view_id: int, features: torch.Tensor) -> None:
        size = features.numel() * features.element_size()
        if size > self.budget_bytes:
            return
        if view_id in self._items:
            replaced = self._items.pop(view_id)
            self._bytes -= replaced.numel() * replaced.element_size()
        while self._items and self._bytes + size > self.budget_bytes:
            _, oldest = self._items.popitem(last=False)
            self._bytes -= oldest.numel() * oldest.element_size()
        self._items[view_id] = features
        self._bytes += size


class DepthPredictor:
    """The network with its feature cache and the run's inference settings."""

    def __init__(self, model: AARMVSNet, device: torch.device, settings: InferenceSettings = InferenceSettings(),
                 feature_cache_mb: int = 2048) -> None:
        self.model = model.to(device).eval()
        self.device = device
        self.settings = settings
        self.dtype = settings.dtype_for(torch.float32)
        self.cache = FeatureCache(feature_cache_mb * 2**20)

    def _features(self, view: PreparedView) -> torch.Tensor:
        cached = self.cache.get(view.view_id)
        if cached is not None:
            return cached
        image = view.image.to(self.device)[None, None]
        with self.settings.autocast(self.device.type, self.dtype):
            features = self.model.extract_features(image)[0, 0]
        self.cache.put(view.view_id, features)
        return features

    @torch.inference_mode()
    def infer(self, views: Sequence[PreparedView], depth_values: np.ndarray) -> dict[str, torch.Tensor]:
        """The network's outputs (``depth``, ``confidence``, ``index``, each ``(1, H, W)``) for ``views[0]``."""
        features = [self._features(view) for view in views]  # cached per view: no stacked copy
        projections = torch.from_numpy(np.stack([view.camera.projection for view in views]).astype(np.float32))
        hypotheses = torch.from_numpy(np.asarray(depth_values, dtype=np.float32))[None]
        return self.model.infer_from_view_features(features, projections[None].to(self.device),
                                                   hypotheses.to(self.device), self.settings)

    def predict(self, views: Sequence[PreparedView], depth_values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Depth and confidence ``(H, W)`` float32 of ``views[0]`` with the others as sources."""
        result = self.infer(views, depth_values)
        depth = result["depth"][0].float().cpu().numpy()
        confidence = result["confidence"][0].float().cpu().numpy()
        return depth, confidence

    @property
    def kernel_dtype(self) -> str:
        """The dtype whose compiled CPU kernels this predictor calls ("fp32" or "bf16")."""
        return "bf16" if self.dtype == torch.bfloat16 else "fp32"

    def warm_up(self) -> None:
        """Runs a tiny sweep on the CPU with these settings, so that the fused engine's compiled kernels
        are loaded from numba's cache (or compiled, on all usable cores at once:
        :func:`~aarmvs.model.engines.kernel_compile.compile_kernels`) now: before forking worker processes,
        which then share them; records that they are cached
        (:func:`aarmvs.model.engines.kernel_cache.will_compile`). For a predictor on the CPU."""
        compiled = resolve_kernels(self.settings.kernels, torch.device("cpu")) is not None
        if compiled and will_compile(self.kernel_dtype):
            compile_kernels(self.kernel_dtype)
        # Two source views: the first, a middle and the last view's calls (each kernel's one signature).
        images = torch.rand(1, 3, 3, 16, 16, generator=torch.Generator().manual_seed(0))
        projections = torch.eye(4).repeat(1, 3, 1, 1)
        projections[0, :, :3, :3] = torch.tensor([[16.0, 0.0, 8.0], [0.0, 16.0, 8.0], [0.0, 0.0, 1.0]])
        projections[0, 1, 0, 3], projections[0, 2, 0, 3] = -1.6, 1.6
        with torch.no_grad():
            self.model(images, projections, torch.tensor([[2.0, 3.0]]), self.settings)
        if compiled:
            record_compiled(self.kernel_dtype)


def inference_settings(options: DepthOptions, device: torch.device) -> InferenceSettings:
    """The run's inference settings from validated depth options (``--dtype auto`` resolved for ``device``)."""
    return InferenceSettings(kernels=options.kernels, refine=options.refine,
                             dtype=TORCH_DTYPES[options.network_dtype(device)])


def build_predictor(options: DepthOptions, device: torch.device | None = None) -> DepthPredictor:
    """Loads the weights onto the device, with the run's inference settings."""
    device = device or resolve_device(options.device)
    model = load_network(options.weights, device=str(device))
    return DepthPredictor(model, device, inference_settings(options, device), options.feature_cache_mb)
