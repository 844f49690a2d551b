"""Depth-map filtering: the photometric (confidence) test and the dynamic geometric consistency test.

**Photometric test.** A pixel is kept when the network's confidence (the probability of the chosen
depth hypothesis) is at least ``confidence_threshold``. The paper uses 0.3; the authors' DTU fusion
script uses ``> 0.35`` and their Tanks and Temples script ``> 0.2``.

**Dynamic geometric consistency** (D2HC-RMVSNet, which AA-RMVSNet follows). For a reference view
``r`` and each source view ``s``:

1. back-project every reference pixel ``p`` with its depth ``d_r(p)`` and project the point into ``s``
   (pixel ``q``);
2. sample the source depth map at ``q`` **bilinearly** (as the authors' ``cv2.remap(INTER_LINEAR)``);
   the sample counts only when all four taps with non-zero weight hold a valid depth (finite, > 0),
   so "no depth" pixels (0 or NaN) and the image border never blend into a sample;
3. back-project ``q`` with the sampled depth and project that point into ``r``: pixel ``p'`` and
   depth ``d'`` in the reference camera.

The reprojection error is ``|p' - p|`` in pixels and the relative depth difference
``|d' - d_r(p)| / d_r(p)``. Source ``s`` *agrees at level i* when the error is below
``i * pixel_factor`` pixels and the difference below ``i * depth_factor``. A pixel passes when, at some
level ``i`` in ``levels``, at least ``i`` sources agree (default levels 2..10, factors 1/4 px and
1/1300: the strictest level asks for 2 sources within 0.5 px and 2/1300). The rule holds for any number
of sources: a level whose ``i`` exceeds the number of sources can never pass, so with 4 sources only
levels 2, 3 and 4 matter. (The authors' script also tests ``count at level 10 >= sources + 1``, which can
never hold, and indexes past its level list with more than 10 sources; neither quirk is reproduced.)

**Fused depth.** A kept pixel's depth is the mean of its own depth and the reprojected depths ``d'`` of
the sources agreeing at one of the levels it passes: by default the *loosest* passing level (the most
sources; closest to the authors, who average over the sources agreeing at level 10), or the
*strictest* one (``average_level="strictest"``).

All tensors are float32 on one device (CPU or CUDA); camera matrices are composed in float64 and
applied as relative rigid motions so pixel coordinates stay accurate to ~1e-4 px in float32.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, NamedTuple, Sequence

import numpy as np
import torch
import torch.nn.functional as F

from aarmvs.errors import AarmvsError
from aarmvs.geometry.camera import Camera

AverageLevel = Literal["strictest", "loosest"]
DEFAULT_LEVELS: tuple[int, ...] = tuple(range(2, 11))

# A bilinear sample is trusted only when the interpolated validity is 1 (all taps valid).
_FULL_VALIDITY = 1.0 - 1e-4


@dataclass
class FilterOptions:
    """Options of the photometric and dynamic geometric tests (defaults: the paper / D2HC)."""

    confidence_threshold: float = 0.3
    """Keep pixels whose confidence is >= this (paper: 0.3; authors' DTU script: 0.35)."""
    levels: tuple[int, ...] = DEFAULT_LEVELS
    """Consistency levels i: at level i, i sources must agree within i*pixel_factor px, i*depth_factor."""
    pixel_factor: float = 0.25
    """Reprojection-error threshold per level, in pixels."""
    depth_factor: float = 1.0 / 1300.0
    """Relative-depth-difference threshold per level."""
    max_sources: int = 10
    """Use the first this-many pair.txt sources (that have depth maps) of each reference view."""
    average_level: AverageLevel = "loosest"
    """Average the depths of the sources agreeing at the loosest or the strictest passing level."""

    def __post_init__(self) -> None:
        if not isinstance(self.levels, str):
            try:
                self.levels = tuple(self.levels)
            except TypeError:
                pass  # validate() reports it

    def validate(self) -> None:
        """Raises :class:`AarmvsError` naming the first bad option."""
        if not (isinstance(self.confidence_threshold, (int, float)) and 0.0 <= self.confidence_threshold <= 1.0):
            raise AarmvsError(f"confidence threshold must be in [0, 1], got {self.confidence_threshold!r}")
        levels = self.levels
        if (
            not isinstance(levels, tuple)
            or not levels
            or not all(isinstance(i, (int, np.integer)) and not isinstance(i, bool) and i >= 1 for i in levels)
        ):
            raise AarmvsError(f"consistency levels must be a non-empty list of integers >= 1, got {levels!r}")
        if list(levels) != sorted(set(levels)):
            raise AarmvsError(f"consistency levels must be strictly increasing, got {list(levels)}")
        for name in ("pixel_factor", "depth_factor"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise AarmvsError(f"{name.replace('_', ' ')} must be a positive number, got {value!r}")
        if not (isinstance(self.max_sources, int) and self.max_sources >= 1):
            raise AarmvsError(f"max sources must be an integer >= 1, got {self.max_sources!r}")
        if self.average_level not in ("strictest", "loosest"):
            raise AarmvsError(f"average level must be 'strictest' or 'loosest', got {self.average_level!r}")


class Reprojection(NamedTuple):
    """The reference -> source -> reference round trip, per source ``(S, H, W)``."""

    depth: torch.Tensor
    """Reprojected depth ``d'`` in the reference camera."""
    pixel_error: torch.Tensor
    """``|p' - p|`` in reference pixels."""
    relative_depth_error: torch.Tensor
    """``|d' - d_r| / d_r``."""
    valid: torch.Tensor
    """Bool: the reference depth, the source sample and the round trip are all usable."""


class ConsistencyResult(NamedTuple):
    """What the geometric test gives one reference view, each ``(H, W)``."""

    mask: torch.Tensor
    """Bool: the pixel passes at some level."""
    fused_depth: torch.Tensor
    """Mean of the pixel's depth and the agreeing reprojected depths (the input depth where not kept)."""
    n_agreeing: torch.Tensor
    """int64: how many sources were averaged (0 where not kept)."""


@dataclass(frozen=True)
class SourceStack:
    """Source depth maps prepared for batched bilinear sampling.

    ``samples`` is ``(S, 2, H, W)``: channel 0 the depth with invalid pixels zeroed, channel 1 the
    validity (1.0 / 0.0). Maps of different sizes are zero-padded right and bottom (padding is
    invalid, and pads do not move pixel coordinates).
    """

    samples: torch.Tensor
    cameras: tuple[Camera, ...] = field(default_factory=tuple)


def valid_depth_mask(depth: torch.Tensor) -> torch.Tensor:
    """Bool mask of usable depths: finite and > 0 (0 and NaN mean "no depth")."""
    return torch.isfinite(depth) & (depth > 0)


def photometric_mask(confidence: torch.Tensor, threshold: float) -> torch.Tensor:
    """Bool mask of pixels whose confidence is >= ``threshold`` (NaN confidence fails)."""
    return confidence >= threshold


def depth_samples(depth: torch.Tensor) -> torch.Tensor:
    """``(H, W)`` depth to the ``(2, H, W)`` [zeroed depth, validity] pair that :class:`SourceStack` holds."""
    valid = valid_depth_mask(depth)
    return torch.stack([torch.where(valid, depth, torch.zeros_like(depth)), valid.to(depth.dtype)])


def stack_sources(samples: Sequence[torch.Tensor], cameras: Sequence[Camera]) -> SourceStack:
    """Stacks per-source ``(2, H, W)`` samples (from :func:`depth_samples`), padding to a common size."""
    if len(samples) != len(cameras):
        raise ValueError(f"{len(samples)} source depth maps but {len(cameras)} cameras")
    if not samples:
        return SourceStack(torch.zeros(0, 2, 1, 1), tuple(cameras))
    height = max(s.shape[-2] for s in samples)
    width = max(s.shape[-1] for s in samples)
    padded = [F.pad(s, (0, width - s.shape[-1], 0, height - s.shape[-2])) for s in samples]
    return SourceStack(torch.stack(padded), tuple(cameras))


def check_depth_matches_camera(depth: torch.Tensor, camera: Camera, name: str) -> None:
    """Raises :class:`AarmvsError` when a depth map and its camera disagree on the size."""
    if depth.ndim != 2 or (depth.shape[1], depth.shape[0]) != (camera.width, camera.height):
        shape = "x".join(str(n) for n in depth.shape[::-1])
        raise AarmvsError(
            f"{name}: depth map is {shape} but its camera is {camera.width}x{camera.height}; "
            "pass cameras at the depth-map resolution"
        )


def _tensor(array: np.ndarray, like: torch.Tensor) -> torch.Tensor:
    """A float64 numpy array as a tensor with ``like``'s dtype and device."""
    return torch.as_tensor(np.ascontiguousarray(array), dtype=like.dtype, device=like.device)


def pixel_coordinates(camera: Camera, like: torch.Tensor) -> torch.Tensor:
    """``(H*W, 2)`` pixel-centre coordinates ``(u, v)`` in row-major order."""
    v, u = torch.meshgrid(
        torch.arange(camera.height, dtype=like.dtype, device=like.device),
        torch.arange(camera.width, dtype=like.dtype, device=like.device),
        indexing="ij",
    )
    return torch.stack([u.reshape(-1), v.reshape(-1)], dim=-1)


def camera_rays(pixels: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Camera-frame rays ``K^-1 (u, v, 1)`` (z = 1) of ``(..., N, 2)`` pixels; ``K^-1`` as ``(..., 3, 3)``."""
    homogeneous = torch.cat([pixels, torch.ones_like(pixels[..., :1])], dim=-1)
    return homogeneous @ K.transpose(-1, -2)


def _relative_poses(ref_cam: Camera, src_cams: Sequence[Camera]) -> tuple[np.ndarray, np.ndarray]:
    """``(S, 3, 3)`` rotations and ``(S, 3)`` translations from reference to source camera frames."""
    rotations = np.stack([cam.R @ ref_cam.R.T for cam in src_cams])
    translations = np.stack([cam.t - rot @ ref_cam.t for cam, rot in zip(src_cams, rotations)])
    return rotations, translations


def _project(points: torch.Tensor, K: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``(S, N, 3)`` camera points through ``(S, 3, 3)`` intrinsics: pixels ``(S, N, 2)``, depths ``(S, N)``."""
    homogeneous = points @ K.transpose(1, 2)
    depth = homogeneous[..., 2]
    return homogeneous[..., :2] / depth.unsqueeze(-1), depth


def reproject(ref_depth: torch.Tensor, ref_cam: Camera, sources: SourceStack) -> Reprojection:
    """The reference -> source -> reference round trip of every reference pixel, all sources at once."""
    check_depth_matches_camera(ref_depth, ref_cam, "reference view")
    height, width = ref_depth.shape
    count = len(sources.cameras)
    ref_valid = valid_depth_mask(ref_depth)
    depth = torch.where(ref_valid, ref_depth, torch.ones_like(ref_depth)).reshape(-1)

    pixels = pixel_coordinates(ref_cam, ref_depth)
    rays = camera_rays(pixels, _tensor(np.linalg.inv(ref_cam.K), ref_depth))
    ref_points = rays * depth.unsqueeze(-1)  # (N, 3) reference camera frame
    rotations, translations = _relative_poses(ref_cam, sources.cameras)
    rotation = _tensor(rotations, ref_depth)
    translation = _tensor(translations, ref_depth).unsqueeze(1)
    src_K = _tensor(np.stack([cam.K for cam in sources.cameras]), ref_depth)
    src_K_inv = _tensor(np.stack([np.linalg.inv(cam.K) for cam in sources.cameras]), ref_depth)

    # Reference pixels into each source.
    src_points = ref_points.unsqueeze(0) @ rotation.transpose(1, 2) + translation  # (S, N, 3)
    src_pixels, src_z = _project(src_points, src_K)
    in_front = torch.isfinite(src_pixels).all(-1) & (src_z > 0)

    sampled_depth, sampled_valid = _sample_bilinear(sources.samples, src_pixels, in_front, height, width)
    usable = in_front & sampled_valid

    # Source pixels with the sampled source depth, back into the reference.
    src_rays = camera_rays(src_pixels, src_K_inv)
    back_points = (src_rays * sampled_depth.unsqueeze(-1) - translation) @ rotation  # R^T (x - t)
    ref_K = _tensor(ref_cam.K, ref_depth).expand(count, 3, 3)
    reprojected_pixels, reprojected_depth = _project(back_points, ref_K)

    pixel_error = torch.linalg.vector_norm(reprojected_pixels - pixels, dim=-1)
    relative_error = (reprojected_depth - depth).abs() / depth
    valid = usable & ref_valid.reshape(1, -1) & (reprojected_depth > 0) & torch.isfinite(pixel_error)
    shape = (count, height, width)
    return Reprojection(
        reprojected_depth.reshape(shape),
        pixel_error.reshape(shape),
        relative_error.reshape(shape),
        valid.reshape(shape),
    )


def _sample_bilinear(
    samples: torch.Tensor, pixels: torch.Tensor, usable: torch.Tensor, height: int, width: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Bilinear source depths at ``(S, N, 2)`` pixels and whether every contributing tap was valid."""
    src_height, src_width = samples.shape[-2:]
    scale = pixels.new_tensor([2.0 / max(src_width - 1, 1), 2.0 / max(src_height - 1, 1)])
    grid = pixels * scale - 1.0
    grid = torch.where(usable.unsqueeze(-1), grid, torch.full_like(grid, -2.0))  # far outside: zeros
    grid = grid.reshape(samples.shape[0], height, width, 2)
    sampled = F.grid_sample(samples, grid, mode="bilinear", padding_mode="zeros", align_corners=True)
    sampled = sampled.reshape(samples.shape[0], 2, -1)
    validity = sampled[:, 1]
    full = validity >= _FULL_VALIDITY
    depth = sampled[:, 0] / validity.clamp_min(_FULL_VALIDITY)
    return depth, full


def required_levels(reprojection: Reprojection, options: FilterOptions) -> torch.Tensor:
    """Per source ``(S, H, W)``: the source agrees at level ``i`` exactly when ``i > required``.

    ``required = max(pixel_error / pixel_factor, relative_depth_error / depth_factor)``; ``inf`` where
    the round trip is invalid.
    """
    required = torch.maximum(
        reprojection.pixel_error / options.pixel_factor,
        reprojection.relative_depth_error / options.depth_factor,
    )
    return torch.where(reprojection.valid, required, torch.full_like(required, math.inf))


def select_level(required: torch.Tensor, options: FilterOptions) -> torch.Tensor:
    """Per pixel ``(H, W)`` the level used for averaging (see ``average_level``), 0 where none passes.

    A pixel passes level ``i`` when at least ``i`` sources have ``required < i``; with fewer than ``i``
    sources, level ``i`` never passes.
    """
    chosen = torch.zeros(required.shape[1:], dtype=torch.int64, device=required.device)
    order = options.levels if options.average_level == "strictest" else options.levels[::-1]
    for level in order:
        if level > required.shape[0]:
            continue  # cannot have `level` agreeing sources
        passes = (required < level).sum(0) >= level
        chosen = torch.where((chosen == 0) & passes, torch.full_like(chosen, level), chosen)
    return chosen


def consistency_from_reprojection(
    ref_depth: torch.Tensor, reprojection: Reprojection, options: FilterOptions
) -> ConsistencyResult:
    """Applies the level rule and averages the agreeing depths."""
    required = required_levels(reprojection, options)
    level = select_level(required, options)
    mask = level > 0
    used = required < level.unsqueeze(0).to(required.dtype)  # level 0 -> nothing used
    n_agreeing = used.sum(0)
    depth_sum = torch.where(used, reprojection.depth, torch.zeros_like(reprojection.depth)).sum(0)
    averaged = (ref_depth + depth_sum) / (1 + n_agreeing).to(ref_depth.dtype)
    return ConsistencyResult(mask, torch.where(mask, averaged, ref_depth), n_agreeing)


def geometric_consistency(
    ref_depth: torch.Tensor,
    ref_cam: Camera,
    src_depths: Sequence[torch.Tensor] | torch.Tensor,
    src_cams: Sequence[Camera],
    options: FilterOptions | None = None,
) -> ConsistencyResult:
    """The dynamic geometric test of one reference view against its sources (batched in one call).

    ``ref_depth`` is ``(H, W)``; ``src_depths`` a sequence of ``(H_s, W_s)`` maps (or an ``(S, H, W)``
    tensor), each with its camera at that map's resolution. All sources given are used (the caller
    picks the first ``max_sources``). 0 / NaN depths mean "no depth" and never pass.
    """
    options = options or FilterOptions()
    options.validate()
    if len(src_depths) != len(src_cams):
        raise ValueError(f"{len(src_depths)} source depth maps but {len(src_cams)} cameras")
    for index, (depth, camera) in enumerate(zip(src_depths, src_cams)):
        check_depth_matches_camera(depth, camera, f"source {index}")
    sources = stack_sources([depth_samples(d.to(ref_depth)) for d in src_depths], src_cams)
    return consistency_for_sources(ref_depth, ref_cam, sources, options)


def consistency_for_sources(
    ref_depth: torch.Tensor, ref_cam: Camera, sources: SourceStack, options: FilterOptions
) -> ConsistencyResult:
    """:func:`geometric_consistency` on a prepared :class:`SourceStack` (options already validated)."""
    if not sources.cameras:
        check_depth_matches_camera(ref_depth, ref_cam, "reference view")
        nothing = torch.zeros_like(ref_depth, dtype=torch.bool)
        return ConsistencyResult(nothing, ref_depth.clone(), torch.zeros_like(ref_depth, dtype=torch.int64))
    reprojection = reproject(ref_depth, ref_cam, sources)
    return consistency_from_reprojection(ref_depth, reprojection, options)
