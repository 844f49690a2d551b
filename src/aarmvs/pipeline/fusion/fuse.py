"""Filtering and fusion of a scene's depth maps into one coloured point cloud with normals.

For every reference view (in the order of ``depths``): the photometric mask (confidence), the dynamic
geometric mask against its first ``max_sources`` pair.txt sources that have depth maps (see
:mod:`aarmvs.pipeline.fusion.filtering`), the fused (averaged) depth of the kept pixels, their world points,
colours from the reference image at the depth-map resolution, and normals from the fused depth map
(:mod:`aarmvs.geometry.normals`, oriented towards the reference camera). Each depth map is prepared once
per scene; everything stays on the depth maps' device; one reference's sources go through one batched
call. The caller writes the PLY (:meth:`FusionResult.write_ply`) and the per-view mask PNGs.

Each kept pixel gives one point, on its own pixel ray at the fused depth (as the authors' mean
average fusion); points of different views are not merged.

Memory stays bounded by the views one reference needs, not by the scene: the inputs are read view by
view from the given mappings (which may load lazily, :class:`aarmvs.pipeline.fusion.views.LazyViews`),
each source's prepared depth map is kept in a small cache (:data:`SOURCE_CACHE_VIEWS`, least recently
used first out; neighbouring references share most sources), and with ``output`` the points go to
the PLY as each view produces them instead of being held.
"""

from __future__ import annotations

import dataclasses
from collections import OrderedDict
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import contextmanager, nullcontext
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np
import torch
from tqdm.auto import tqdm

from aarmvs.errors import AarmvsError
from aarmvs.geometry.camera import Camera
from aarmvs.io.ply import PlyWriter, PointCloud, write_ply
from aarmvs.model.engines.kernel_cache import cache_folder, record_compiled, will_compile
from aarmvs.pipeline.fusion.filtering import (
    DepthResolution,
    Engine,
    SourceStack,
    check_depth_matches_camera,
    consistency_for_sources,
    depth_samples,
    image_contrast,
    photometric_mask,
    pixel_coordinates,
    resolution_thresholds,
    stack_sources,
    use_compiled,
    valid_depth_mask,
)
from aarmvs.geometry.normals import depth_normals
from aarmvs.pipeline.fusion.options import DEFAULT_MAX_TILT_DEGREES, FilterOptions, FusionOptions
from aarmvs.pipeline.fusion.roi import RegionOfInterest
from aarmvs.progress import format_seconds, log


@dataclass(frozen=True)
class ViewMasks:
    """Per-view bool masks ``(H, W)`` at the depth-map resolution."""

    photometric: np.ndarray
    geometric: np.ndarray
    final: np.ndarray


@dataclass(frozen=True)
class ViewStats:
    """Pixel counts of one reference view's filtering."""

    view_id: int
    sources: tuple[int, ...]
    pixels: int
    valid_depth: int
    photometric: int
    geometric: int
    final: int
    pixel_factor: tuple[float, float] = (0.0, 0.0)
    """Smallest and largest reprojection threshold per level over the valid pixels (px)."""
    depth_factor: tuple[float, float] = (0.0, 0.0)
    """Smallest and largest relative depth threshold per level over the valid pixels."""
    outside_roi: int = 0
    """Pixels that passed both tests but whose point lies outside the region of interest (dropped)."""

    def as_dict(self) -> dict:
        """JSON-ready."""
        return dataclasses.asdict(self)


#: Prepared source depth maps kept between references (each ``(H + 2) x (W + 2)`` float32: 7.7 MB at
#: 1600x1200); two references' worth of the default 10 sources.
SOURCE_CACHE_VIEWS = 21


@dataclass(frozen=True)
class FusionResult:
    """The fused cloud (``N`` points) and what filtering did per view.

    When the points were written to a PLY as they were made (``output``), ``points``, ``colors``,
    ``normals`` and ``point_views`` are None and ``path`` names the file."""

    points: np.ndarray | None
    """(N, 3) float32 world points."""
    colors: np.ndarray | None
    """(N, 3) uint8 RGB from the reference images (None when no images were given)."""
    normals: np.ndarray | None
    """(N, 3) float32 unit world-frame normals, facing the view each point came from."""
    point_views: np.ndarray | None
    """(N,) int32: the reference view of each point."""
    masks: dict[int, ViewMasks]
    stats: dict[int, ViewStats]
    point_count: int = 0
    """N."""
    path: Path | None = None
    """The PLY the points were written to (None: they are held here)."""

    def point_cloud(self):
        """As an :class:`aarmvs.io.ply.PointCloud` (read back from ``path`` when the points were written)."""
        if self.points is None:
            from aarmvs.io.ply import read_ply

            return read_ply(self.path)
        return PointCloud(self.points, self.colors, self.normals)

    def write_ply(self, path: str | Path) -> None:
        """Writes the cloud as one binary PLY (points, colours, normals)."""
        if self.points is None:
            raise ValueError(f"the points were written to {self.path} as they were made")
        write_ply(path, self.points, colors=self.colors, normals=self.normals)


def source_ids(
    ref_id: int, pairs: Mapping[int, Sequence], available: Mapping[int, object], max_sources: int
) -> list[int]:
    """The first ``max_sources`` sources of ``ref_id`` in pair order that have depth maps.

    ``pairs`` maps a view to source ids, or to ``(id, score)`` tuples as :func:`aarmvs.io.pairs.read_pairs`
    gives. The reference itself is never its own source.
    """
    chosen: list[int] = []
    for entry in pairs.get(ref_id, ()):
        src = int(entry[0] if isinstance(entry, (tuple, list)) else entry)
        if src != ref_id and src in available and src not in chosen:
            chosen.append(src)
        if len(chosen) == max_sources:
            break
    return chosen


def _reference_colors(image: np.ndarray, view_id: int, depth_shape: tuple[int, int]) -> np.ndarray:
    """The reference image as ``(H, W, 3)`` uint8, checked against the depth-map size."""
    image = np.asarray(image)
    if image.ndim == 2:
        image = np.repeat(image[..., None], 3, axis=-1)
    if image.ndim != 3 or image.shape[2] not in (3, 4):
        raise AarmvsError(f"view {view_id}: image must be HxWx3, got shape {image.shape}")
    if image.shape[:2] != depth_shape:
        raise AarmvsError(
            f"view {view_id}: image is {image.shape[1]}x{image.shape[0]} but the depth map is "
            f"{depth_shape[1]}x{depth_shape[0]}; pass images at the depth-map resolution"
        )
    if image.dtype == np.uint16:
        image = (image >> 8).astype(np.uint8)
    elif image.dtype != np.uint8:
        raise AarmvsError(f"view {view_id}: image must be uint8 or uint16, got {image.dtype}")
    return image[..., :3]


def _camera_points(depth: torch.Tensor, camera: Camera) -> torch.Tensor:
    """``(3, H, W)`` camera-frame points of a depth map (planes x, y, z)."""
    inverse_K = torch.as_tensor(np.linalg.inv(camera.K), dtype=depth.dtype, device=depth.device)
    pixels = pixel_coordinates(camera, depth)
    rays = inverse_K[:, :2] @ pixels + inverse_K[:, 2:]  # (3, N), z = 1
    return (rays * depth.reshape(1, -1)).view(3, camera.height, camera.width)


def _to_world(camera_points: torch.Tensor, camera: Camera, translate: bool = True) -> torch.Tensor:
    """``(3, N)`` camera-frame points (or, without ``translate``, directions) to world ``(N, 3)``."""
    rotation = torch.as_tensor(camera.R.T, dtype=camera_points.dtype, device=camera_points.device)
    world = (rotation @ camera_points).T
    if translate:
        world = world + torch.as_tensor(camera.center, dtype=camera_points.dtype, device=camera_points.device)
    return world


def _describe_views(view_ids: Sequence[int]) -> str:
    """``0, 1, 2`` or, for many, ``0, 1, ..., 48 (49 views)``."""
    if len(view_ids) <= 8:
        return ", ".join(str(v) for v in view_ids)
    return f"{', '.join(str(v) for v in view_ids[:3])}, ..., {view_ids[-1]} ({len(view_ids)} views)"


@dataclass
class _ViewPoints:
    """The kept points of one view (world frame, on the CPU)."""

    points: torch.Tensor
    normals: torch.Tensor
    colors: np.ndarray | None


def fuse_scene(
    depths: Mapping[int, torch.Tensor],
    confidences: Mapping[int, torch.Tensor] | None,
    cameras: Mapping[int, Camera],
    images: Mapping[int, np.ndarray] | None,
    pairs: Mapping[int, Sequence],
    options: FilterOptions = FusionOptions(),
    progress: bool = False,
    resolutions: Mapping[int, DepthResolution] | None = None,
    roi: RegionOfInterest | None = None,
    output: str | Path | None = None,
    engine: Engine = "auto",
) -> FusionResult:
    """Filters every depth map against its sources and fuses the survivors into one cloud.

    ``options`` are validated by the caller (``options.validate()`` at the command's boundary, as
    :func:`aarmvs.pipeline.run.reconstruct.reconstruct` does); they are not checked again here.

    ``depths`` / ``confidences``: per view ``(H, W)`` float tensors on one device (confidences None:
    no photometric test). ``cameras``: per view at its depth map's resolution. ``images``: per view
    ``(H, W, 3)`` uint8 at the depth-map resolution (None: no colours, and level 0 passes only without its
    texture test, ``level_zero_contrast=0``). ``pairs``: view -> sources in
    pair order. ``resolutions``: per view the hypotheses its depth map came from; the geometric
    thresholds then follow them (see :mod:`aarmvs.pipeline.fusion.filtering`), else they are fixed.
    ``output``: a PLY that the points are written to as each view makes them (atomically: it appears
    when fusion is done; the result then holds no points). Any mapping may load its views lazily.
    ``engine``: the compiled CPU path or the eager tensor code (:func:`~.filtering.use_compiled`).
    Raises :class:`AarmvsError` for inputs that do not belong together and when no point survives.
    """
    normal_tilt = getattr(options, "normal_max_tilt", DEFAULT_MAX_TILT_DEGREES)
    view_ids = [int(v) for v in depths]
    if not view_ids:
        raise AarmvsError("no depth maps to fuse")
    _check_inputs(depths, confidences, cameras, images)
    samples = _SampleCache(lambda view_id: depth_samples(depths[view_id].float()), SOURCE_CACHE_VIEWS)

    points = _PointCollector() if output is None else None
    masks: dict[int, ViewMasks] = {}
    stats: dict[int, ViewStats] = {}
    with (PlyWriter(output, colors=images is not None, normals=True) if output is not None else nullcontext()) as writer, \
            _BackgroundWrites(writer) as background, _compiled_path(engine, depths[view_ids[0]], progress):
        for ref_id in tqdm(view_ids, desc="fusion", unit="view", disable=not progress):
            sources = source_ids(ref_id, pairs, depths, options.max_sources)
            stack = stack_sources([samples.get(s) for s in sources], [cameras[s] for s in sources])
            resolution = None if resolutions is None else resolutions.get(ref_id)
            colors = None if images is None else _reference_colors(images[ref_id], ref_id, tuple(depths[ref_id].shape))
            view_masks, view_stats, piece = _fuse_view(
                ref_id, depths[ref_id], None if confidences is None else confidences[ref_id],
                cameras[ref_id], colors, stack, sources, options, normal_tilt, resolution, roi, engine)
            del stack
            masks[ref_id], stats[ref_id] = view_masks, view_stats
            if writer is not None:
                background.add(piece.points.numpy(), piece.colors, piece.normals.numpy())
            else:
                points.add(piece, ref_id)
        if not any(view.final for view in stats.values()):
            _nothing_survived(view_ids, options)  # raised inside the block: no file is left
    if points is None:
        return FusionResult(None, None, None, None, masks, stats, writer.count, Path(output))
    return points.result(images is not None, masks, stats)


def _nothing_survived(view_ids: Sequence[int], options: FilterOptions) -> None:
    raise AarmvsError(
        f"no points survived filtering for views {_describe_views(view_ids)}; lower --confidence "
        f"(now {options.confidence_threshold:g}) or loosen the geometric check (levels, pixel/depth "
        "factors), and check that the depth maps, cameras and pairs belong together"
    )


@contextmanager
def _compiled_path(engine: Engine, like: torch.Tensor, show: bool):
    """Within: the compiled path's thread arrangement (:func:`aarmvs.pipeline.fusion.compiled.kernel_threads`),
    its kernels compiled first where they are not cached yet (one line says so); nothing for the eager path."""
    if not use_compiled(engine, like):
        yield
        return
    from aarmvs.pipeline.fusion import compiled

    if will_compile(compiled.KERNELS, compiled.SOURCE):
        log(f"compiling the CPU fusion kernels (once per numba version and CPU: about "
            f"{format_seconds(compiled.COMPILE_SECONDS)}, cached in {cache_folder()})", show)
        warm_up_compiled_kernels()
    with compiled.kernel_threads():
        yield


def warm_up_compiled_kernels() -> None:
    """Compiles (or loads from the cache) every kernel of the compiled CPU path, by filtering one view of a tiny
    generated scene (three cameras over a textured plane, level 0's texture test on), and records them as
    cached (:func:`aarmvs.model.engines.kernel_cache.record_compiled`)."""
    from aarmvs.pipeline.fusion import compiled

    height, width = 16, 24
    K = np.array([[20.0, 0.0, width / 2], [0.0, 20.0, height / 2], [0.0, 0.0, 1.0]])
    cameras = [Camera(K, np.eye(3), np.array([-0.5 * index, 0.0, 0.0]), width, height) for index in range(3)]
    depth = torch.full((height, width), 10.0)
    colors = np.random.default_rng(0).integers(0, 256, (height, width, 3), dtype=np.uint8)
    stack = stack_sources([depth_samples(depth)] * 2, cameras[1:])
    with compiled.kernel_threads():
        _fuse_view(0, depth, torch.full_like(depth, 0.9), cameras[0], colors, stack, [1, 2], FusionOptions(),
                   DEFAULT_MAX_TILT_DEGREES, engine="compiled")
    record_compiled(compiled.KERNELS, compiled.SOURCE)


class _BackgroundWrites:
    """A view's points go to the PLY on a thread of their own while the next view is filtered (numpy's
    copies and the file write release the GIL); at most one view's write is pending, and its error, if
    any, is raised at the next ``add`` or at the end of the block. With no writer it does nothing."""

    def __init__(self, writer: PlyWriter | None) -> None:
        self.writer = writer
        self.pool = ThreadPoolExecutor(1) if writer is not None else None
        self.pending: Future | None = None

    def __enter__(self) -> "_BackgroundWrites":
        return self

    def add(self, points: np.ndarray, colors: np.ndarray | None, normals: np.ndarray) -> None:
        self.wait()
        self.pending = self.pool.submit(self.writer.add, points, colors, normals)

    def wait(self) -> None:
        pending, self.pending = self.pending, None
        if pending is not None:
            pending.result()

    def __exit__(self, kind, value, traceback) -> None:
        if self.pool is None:
            return
        try:
            if kind is None:
                self.wait()
            elif self.pending is not None:
                self.pending.exception()  # finished before the file is removed; the first error wins
        finally:
            self.pool.shutdown()


class _SampleCache:
    """Prepared source depth maps by view id, at most ``capacity`` of them (least recently used out)."""

    def __init__(self, prepare: Callable[[int], torch.Tensor], capacity: int) -> None:
        self.prepare, self.capacity = prepare, capacity
        self.entries: OrderedDict[int, torch.Tensor] = OrderedDict()

    def get(self, view_id: int) -> torch.Tensor:
        if view_id in self.entries:
            self.entries.move_to_end(view_id)
            return self.entries[view_id]
        value = self.prepare(view_id)
        self.entries[view_id] = value
        while len(self.entries) > self.capacity:
            self.entries.popitem(last=False)
        return value


class _PointCollector:
    """The views' kept points, held until the end and then put together into one set of arrays."""

    def __init__(self) -> None:
        self.pieces: list[_ViewPoints] = []
        self.views: list[int] = []

    def add(self, piece: _ViewPoints, view_id: int) -> None:
        if piece.points.shape[0]:
            self.pieces.append(piece)
            self.views.append(view_id)

    def result(self, with_colors: bool, masks: dict[int, ViewMasks], stats: dict[int, ViewStats]) -> FusionResult:
        """The arrays, filled piece by piece (each piece let go once copied: never two copies of the cloud)."""
        total = sum(piece.points.shape[0] for piece in self.pieces)
        points = np.empty((total, 3), np.float32)
        normals = np.empty((total, 3), np.float32)
        colors = np.empty((total, 3), np.uint8) if with_colors else None
        point_views = np.empty(total, np.int32)
        start = 0
        for view_id in self.views:
            piece = self.pieces.pop(0)
            end = start + piece.points.shape[0]
            points[start:end] = piece.points.numpy()
            normals[start:end] = piece.normals.numpy()
            if colors is not None:
                colors[start:end] = piece.colors
            point_views[start:end] = view_id
            start = end
        return FusionResult(points, colors, normals, point_views, masks, stats, total)


def _check_inputs(
    depths: Mapping[int, torch.Tensor],
    confidences: Mapping[int, torch.Tensor] | None,
    cameras: Mapping[int, Camera],
    images: Mapping[int, np.ndarray] | None,
) -> torch.device:
    """Checks every view's inputs once, before any work (one view at a time: lazy mappings load each once
    here); the depth maps' device."""
    device = None
    for view_id in depths:
        depth = depths[view_id]
        device = depth.device if device is None else device
        if view_id not in cameras:
            raise AarmvsError(f"view {view_id}: no camera")
        if depth.device != device:
            raise AarmvsError(f"view {view_id}: depth map is on {depth.device}, the others on {device}")
        check_depth_matches_camera(depth, cameras[view_id], f"view {view_id}")
        if confidences is not None:
            if view_id not in confidences:
                raise AarmvsError(f"view {view_id}: no confidence map")
            if confidences[view_id].shape != depth.shape:
                raise AarmvsError(f"view {view_id}: confidence map and depth map differ in size")
        if images is not None and view_id not in images:
            raise AarmvsError(f"view {view_id}: no image")
    return device


def _fuse_view(
    ref_id: int,
    depth: torch.Tensor,
    confidence: torch.Tensor | None,
    camera: Camera,
    colors: np.ndarray | None,
    stack: SourceStack,
    sources: list[int],
    options: FilterOptions,
    normal_tilt: float,
    resolution: DepthResolution | None = None,
    roi: RegionOfInterest | None = None,
    engine: Engine = "auto",
) -> tuple[ViewMasks, ViewStats, _ViewPoints]:
    """Filters one reference view (its depth, confidence or None, camera and ``(H, W, 3)`` colours or None)
    and returns its masks, counts and kept points."""
    depth = depth.float()
    thresholds = resolution_thresholds(options, resolution, depth)
    confidence = None if confidence is None else confidence.to(depth)
    level_zero = 0 in options.levels and confidence is not None and options.level_zero_contrast > 0
    contrast = image_contrast(colors, depth, engine) if level_zero and colors is not None else None
    consistency = consistency_for_sources(depth, camera, stack, options, thresholds, confidence, contrast,
                                          engine=engine)
    thresholds = consistency.thresholds
    valid = valid_depth_mask(depth)
    if confidence is not None:
        photometric = photometric_mask(confidence, options.confidence_threshold) & valid
    else:
        photometric = valid
    final = photometric & consistency.mask

    if use_compiled(engine, depth):
        final_np, piece = _compiled_points(consistency.fused_depth, final, camera, colors, normal_tilt, roi)
    else:
        final_np, piece = _eager_points(consistency.fused_depth, final, camera, colors, normal_tilt, roi)
    outside_roi = int(final.sum()) - int(final_np.sum())
    view_masks = ViewMasks(photometric.cpu().numpy(), consistency.mask.cpu().numpy(), final_np)
    view_stats = ViewStats(
        view_id=ref_id,
        sources=tuple(sources),
        pixels=int(depth.numel()),
        valid_depth=int(valid.sum()),
        photometric=int(view_masks.photometric.sum()),
        geometric=int(view_masks.geometric.sum()),
        final=int(final_np.sum()),
        pixel_factor=_value_range(thresholds.pixel, valid),
        depth_factor=_value_range(thresholds.depth, valid),
        outside_roi=outside_roi,
    )
    return view_masks, view_stats, piece


def _eager_points(fused_depth: torch.Tensor, final: torch.Tensor, camera: Camera, colors: np.ndarray | None,
                  normal_tilt: float, roi: RegionOfInterest | None) -> tuple[np.ndarray, _ViewPoints]:
    """The kept pixels (``final`` less those outside ``roi``) and their world points, normals and colours,
    with tensor operations on the depth map's device."""
    camera_points = _camera_points(fused_depth, camera)
    normals = depth_normals(camera_points, final, (camera.K[0, 0], camera.K[1, 1]), normal_tilt)
    if roi is not None:  # after the normals: the box keeps points, it does not change their surface
        final = final & roi.contains_tensor(_to_world(camera_points.reshape(3, -1), camera)).view(final.shape)
    kept_points = _to_world(camera_points[:, final], camera)
    kept_normals = _to_world(normals[:, final], camera, translate=False)
    final_np = final.cpu().numpy()
    kept_colors = None if colors is None else colors[final_np]
    # Points leave the device view by view, so device memory holds one view's worth.
    return final_np, _ViewPoints(kept_points.cpu(), kept_normals.cpu(), kept_colors)


def _compiled_points(fused_depth: torch.Tensor, final: torch.Tensor, camera: Camera, colors: np.ndarray | None,
                     normal_tilt: float, roi: RegionOfInterest | None) -> tuple[np.ndarray, _ViewPoints]:
    """:func:`_eager_points` by the compiled CPU kernels (:func:`aarmvs.pipeline.fusion.compiled.view_points`)."""
    from aarmvs.pipeline.fusion import compiled

    points, normals, kept_colors = compiled.view_points(fused_depth, final, camera, colors, normal_tilt)
    final_np = final.numpy()
    if roi is not None:
        inside = roi.contains_tensor(torch.from_numpy(points)).numpy()
        final_np = final_np.copy()
        final_np[final_np] = inside
        points, normals = points[inside], normals[inside]
        kept_colors = None if kept_colors is None else kept_colors[inside]
    return final_np, _ViewPoints(torch.from_numpy(points), torch.from_numpy(normals), kept_colors)


def _value_range(values: float | torch.Tensor, valid: torch.Tensor) -> tuple[float, float]:
    """``(min, max)`` of a number or of a tensor over ``valid`` (the number twice when none is valid)."""
    if not isinstance(values, torch.Tensor) or not bool(valid.any()):
        value = float(values) if not isinstance(values, torch.Tensor) else float(values.flatten()[0])
        return value, value
    chosen = values[valid]
    return float(chosen.min()), float(chosen.max())
