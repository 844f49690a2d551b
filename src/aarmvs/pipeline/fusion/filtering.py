"""Depth-map filtering: the photometric (confidence) test and the dynamic geometric consistency test.

**Photometric test.** A pixel is kept when the network's confidence (the probability of the chosen
depth hypothesis) is at least ``confidence_threshold``. The paper uses 0.3; the authors' DTU fusion
script uses ``> 0.35`` and their Tanks and Temples script ``> 0.2``.

**Dynamic geometric consistency** (D2HC-RMVSNet, which AA-RMVSNet follows). For a reference view
``r`` and each source view ``s``:

1. back-project every reference pixel ``p`` with its depth ``d_r(p)`` and project the point into ``s``
   (pixel ``q``);
2. sample the source depth map at ``q`` **bilinearly** (as the authors' ``cv2.remap(INTER_LINEAR)``);
   the sample counts only when the four pixels around ``q`` all hold a valid depth (finite, > 0), so
   "no depth" pixels (0 or NaN) never blend into a sample, and a ``q`` outside the source image (or a
   point behind the source camera) gives no sample;
3. back-project ``q`` with the sampled depth and project that point into ``r``: pixel ``p'`` and
   depth ``d'`` in the reference camera.

The reprojection error is ``|p' - p|`` in pixels and the relative depth difference
``|d' - d_r(p)| / d_r(p)``. Source ``s`` *agrees at level i* when the error is below
``i * pixel_factor`` pixels and the difference below ``i * depth_factor``. A pixel passes when, at some
level ``i`` in ``levels``, at least ``i`` sources agree (the authors' levels 2..10 with the paper's
factors 1/4 px and 1/1300: the strictest level asks for 2 sources within 0.5 px and 2/1300). The rule
holds for any number of sources: a level whose ``i`` exceeds the number of sources can never pass, so
with 4 sources only levels 2, 3 and 4 matter. (The authors' script also tests ``count at level 10 >=
sources + 1``, which can never hold, and indexes past its level list with more than 10 sources; neither
quirk is reproduced.)

**Levels 1 and 0 where no source opposes** (not in the paper; default ``levels`` 0..10, ``level_one=
"unopposed"``). Surface that only one source sees (the others look at it from outside their frame, or
see something in front of it) can never pass the authors' rule. Level 1 keeps a pixel that one source
confirms within ``level_one_factor`` (1) times the factors, unless some source *opposes* it: the
source's own depth at ``q`` lies beyond the reference point's depth ``z`` in that source by more than
the loosest level's tolerance, ``(d_s(q) - z) / z > max(levels) * depth_factor``, i.e. the source sees
through where the point would be
(a free-space violation in the visibility-based fusion of Merrell et al., which the paper cites). A
source that sees something in front of the point (an occluder) or has no sample does not oppose.
``level_one="always"`` drops the test; ``levels`` 2..10
(:data:`~aarmvs.pipeline.fusion.options.AUTHORS_LEVELS`) is the authors' rule. Level 0 keeps a pixel
that no source confirms when its confidence is at least ``level_zero_confidence`` (0.5), no source
opposes it, and the reference image has texture there (:func:`image_contrast`, the grey levels'
deviation over 5x5 pixels, at least ``level_zero_contrast``, 1 of 255): surface the other views see
wrongly or not at all (on the generated scenes most missed surface is seen by two views, one of them
wrong there; docs/pipeline.md). A uniform patch (a black backdrop) gives the network nothing to match,
so a confident depth there is a guess that no source can confirm. Its depth is its own.
Levels 1 and 0 only add pixels; those passing at level 2 or above are averaged as by the authors'
rule, unless ``average_level="strictest"`` picks level 1 for them.

**Thresholds that follow the depth resolution** (not in the paper; the default when the hypotheses
are known, see :class:`DepthResolution`). The paper set 1/4 px and 1/1300 for DTU at D=512 with 1 mm
steps from 425 mm: a relative hypothesis spacing of at most ``1/425``. A depth map quantised more
coarsely disagrees with its sources by more, so both factors grow in proportion, per pixel::

    scale = max(1, effective_spacing(d) / d * 425)
    pixel_factor = 1/4 * scale        depth_factor = 1/1300 * scale

where ``effective_spacing(d)`` is the hypothesis spacing at the pixel's depth ``d`` (constant for a
linear sweep, ``d^2`` times the inverse-depth step for an inverse one) times the refinement's residual
(:data:`REFINED_SPACING`: 1 for winner-take-all, less for sub-hypothesis depth). At or below the
paper's resolution the factors are exactly the paper's (the ``dtu`` preset at D=512); the depth factor
never exceeds ``1 / (2 * largest level)``. A ``pixel_factor`` or ``depth_factor`` given in the options is
used as it is, everywhere.

**Fused depth.** A kept pixel's depth is the mean of its own depth and the reprojected depths ``d'`` of
the sources agreeing at one of the levels it passes: by default the *loosest* passing level (the most
sources; closest to the authors, who average over the sources agreeing at level 10), or the
*strictest* one (``average_level="strictest"``).

All tensors are float32 on one device (CPU or CUDA); the camera matrices of each reference/source pair
are composed in float64 first, so exact depth maps round-trip to ~1e-4 px in float32. Invalid values
travel as NaN (invalid reference depths as 0) and simply never agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Iterator, Literal, NamedTuple, Sequence

import numpy as np
import torch
import torch.nn.functional as F

from aarmvs.errors import AarmvsError
from aarmvs.geometry.camera import Camera
from aarmvs.pipeline.fusion.options import FilterOptions

#: The paper's factors per level (D2HC-RMVSNet, AA-RMVSNet).
PAPER_PIXEL_FACTOR = 0.25
PAPER_DEPTH_FACTOR = 1.0 / 1300.0
#: The coarsest relative hypothesis spacing the paper's factors were set for: 1 mm steps from 425 mm.
PAPER_RELATIVE_SPACING = 1.0 / 425.0
#: Depth error left after sub-hypothesis refinement, as a share of winner-take-all's (the ratio of the
#: median absolute depth errors measured on generated scenes, docs/pipeline.md).
REFINED_SPACING: dict[str, float] = {"none": 1.0, "parabola": 0.64, "window": 0.70}


class Thresholds(NamedTuple):
    """The factors per level: numbers, or ``(H, W)`` tensors (one per reference pixel)."""

    pixel: float | torch.Tensor
    depth: float | torch.Tensor


@dataclass(frozen=True)
class DepthResolution:
    """The hypotheses a depth map was computed with: ``count`` from ``first`` to ``last``, uniform in
    depth or (``inverse``) in inverse depth, and the refinement that was applied."""

    first: float
    last: float
    count: int
    inverse: bool = False
    refine: str = "none"

    @staticmethod
    def from_cam(cam, refine: str = "none", path: str = "cam file") -> "DepthResolution":
        """From an MVSNet cam file (read from ``path``) whose depth line is ``first step count last``, as
        the depth stage writes it: linear when ``first + step (count - 1) == last``, else uniform in
        inverse depth."""
        count = int(cam.num_depth or 0)
        if count < 2 or cam.depth_max is None:
            raise AarmvsError(f"{path}: the depth line needs the first hypothesis, the step, the count (>= 2) "
                              "and the last hypothesis, as the depth stage writes it")
        linear_end = cam.depth_min + cam.depth_interval * (count - 1)
        inverse = abs(linear_end - cam.depth_max) > 1e-3 * abs(cam.depth_interval) * count
        return DepthResolution(float(cam.depth_min), float(cam.depth_max), count, inverse, refine)

    def relative_spacing(self, depth: torch.Tensor) -> torch.Tensor:
        """Hypothesis spacing at ``depth`` divided by ``depth`` (float64), times the refinement's residual."""
        depth = depth.double()
        if self.inverse:
            inverse_step = abs(1.0 / self.first - 1.0 / self.last) / (self.count - 1)
            spacing = depth * inverse_step
        else:
            spacing = abs(self.last - self.first) / (self.count - 1) / depth
        return spacing * REFINED_SPACING[self.refine]


def fixed_thresholds(options: FilterOptions) -> Thresholds:
    """The options' factors, the paper's where unset."""
    return Thresholds(
        PAPER_PIXEL_FACTOR if options.pixel_factor is None else options.pixel_factor,
        PAPER_DEPTH_FACTOR if options.depth_factor is None else options.depth_factor,
    )


def resolution_thresholds(options: FilterOptions, resolution: DepthResolution | None,
                          depth: torch.Tensor) -> Thresholds:
    """Per-pixel factors that follow the depth resolution (module docstring); fixed where the options set
    them or ``resolution`` is None."""
    fixed = fixed_thresholds(options)
    if resolution is None or (options.pixel_factor is not None and options.depth_factor is not None):
        return fixed
    valid = valid_depth_mask(depth)
    spacing = resolution.relative_spacing(torch.where(valid, depth, torch.ones_like(depth)))
    ceiling = 1.0 / (2 * max(options.levels) * PAPER_DEPTH_FACTOR)
    scale = torch.where(valid, spacing / PAPER_RELATIVE_SPACING, 1.0).clamp_(1.0, max(1.0, ceiling))
    pixel = fixed.pixel if options.pixel_factor is not None else (PAPER_PIXEL_FACTOR * scale).to(depth.dtype)
    depth_factor = fixed.depth if options.depth_factor is not None else (PAPER_DEPTH_FACTOR * scale).to(depth.dtype)
    return Thresholds(pixel, depth_factor)


def measured_thresholds(thresholds: Thresholds, pixel_error: torch.Tensor, relative_error: torch.Tensor,
                        options: FilterOptions) -> Thresholds:
    """The factors scaled to the disagreement measured between the view and its sources.

    ``pixel_error`` / ``relative_error`` are the round trip's ``(S, H, W)`` (NaN: no sample). Over
    every (source, pixel) pair that agrees within the loosest level, the median of the errors in units
    of ``thresholds`` is the view's measured error ``m`` (one for pixels, one for depth). Each factor becomes ``thresholds * error_multiple * m``,
    never below the paper's factors nor above the resolution rule's ceiling. A factor the options set
    stays as it is, and with no matched pixel the thresholds stay as given.
    """
    pixel_units = pixel_error / thresholds.pixel
    depth_units = relative_error / thresholds.depth
    matched = torch.maximum(pixel_units, depth_units) < max(options.levels)  # NaN: never
    if not bool(matched.any()):
        return thresholds
    scales = [float(units[matched].median()) * options.error_multiple for units in (pixel_units, depth_units)]
    ceiling = 1.0 / (2 * max(options.levels))
    pixel = (thresholds.pixel if options.pixel_factor is not None
             else _at_least(thresholds.pixel * scales[0], PAPER_PIXEL_FACTOR, math.inf))
    depth = (thresholds.depth if options.depth_factor is not None
             else _at_least(thresholds.depth * scales[1], PAPER_DEPTH_FACTOR, ceiling))
    return Thresholds(pixel, depth)


def _at_least(values: float | torch.Tensor, floor: float, ceiling: float) -> float | torch.Tensor:
    """``values`` clamped to ``[floor, max(floor, ceiling)]`` (numbers or tensors)."""
    top = max(floor, ceiling)
    if isinstance(values, torch.Tensor):
        return values.clamp(floor, top)
    return min(max(values, floor), top)


class Reprojection(NamedTuple):
    """The reference -> source -> reference round trip, per source ``(S, H, W)``; NaN where invalid."""

    depth: torch.Tensor
    """Reprojected depth ``d'`` in the reference camera."""
    pixel_error: torch.Tensor
    """``|p' - p|`` in reference pixels."""
    relative_depth_error: torch.Tensor
    """``|d' - d_r| / d_r``."""
    source_gap: torch.Tensor
    """``(d_s(q) - z) / z`` with ``z`` the reference point's depth in the source: > 0 where the source sees
    a surface beyond the point (see :func:`opposed_mask`)."""
    valid: torch.Tensor
    """Bool: the reference depth, the source sample and the round trip are all usable."""


class ConsistencyResult(NamedTuple):
    """What the geometric test gives one reference view, each ``(H, W)``, and the factors it used."""

    mask: torch.Tensor
    """Bool: the pixel passes at some level."""
    fused_depth: torch.Tensor
    """Mean of the pixel's depth and the agreeing reprojected depths (the input depth where not kept)."""
    n_agreeing: torch.Tensor
    """int64: how many sources were averaged (0 where not kept)."""
    thresholds: Thresholds | None = None
    """The factors per level the test applied (after :func:`measured_thresholds` where asked)."""


@dataclass(frozen=True)
class SourceStack:
    """Source depth maps prepared for batched bilinear sampling.

    ``samples`` is ``(S, 1, H + 2, W + 2)``: each depth map with invalid pixels set to NaN inside a
    one-pixel NaN border (so any sample touching "no depth" or leaving the image is NaN). Maps of
    different sizes are NaN-padded right and bottom, which moves no pixel coordinate.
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
    """``(H, W)`` depth to the ``(1, H + 2, W + 2)`` NaN-bordered map a :class:`SourceStack` holds."""
    clean = torch.where(valid_depth_mask(depth), depth, torch.full_like(depth, math.nan))
    return F.pad(clean, (1, 1, 1, 1), value=math.nan).unsqueeze(0)


def stack_sources(samples: Sequence[torch.Tensor], cameras: Sequence[Camera]) -> SourceStack:
    """Stacks per-source samples (from :func:`depth_samples`), NaN-padding them to a common size."""
    if len(samples) != len(cameras):
        raise ValueError(f"{len(samples)} source depth maps but {len(cameras)} cameras")
    if not samples:
        return SourceStack(torch.zeros(0, 1, 3, 3), tuple(cameras))
    height = max(s.shape[-2] for s in samples)
    width = max(s.shape[-1] for s in samples)
    padded = [s if s.shape[-2:] == (height, width) else
              F.pad(s, (0, width - s.shape[-1], 0, height - s.shape[-2]), value=math.nan) for s in samples]
    return SourceStack(torch.stack(padded), tuple(cameras))


def check_depth_matches_camera(depth: torch.Tensor, camera: Camera, name: str) -> None:
    """Raises :class:`AarmvsError` when a depth map and its camera disagree on the size."""
    if depth.ndim != 2 or (depth.shape[1], depth.shape[0]) != (camera.width, camera.height):
        shape = "x".join(str(n) for n in depth.shape[::-1])
        raise AarmvsError(
            f"{name}: depth map is {shape} but its camera is {camera.width}x{camera.height}; "
            "pass cameras at the depth-map resolution"
        )


def pixel_coordinates(camera: Camera, like: torch.Tensor) -> torch.Tensor:
    """``(2, H*W)`` pixel-centre coordinates ``(u, v)`` in row-major pixel order."""
    v, u = torch.meshgrid(
        torch.arange(camera.height, dtype=like.dtype, device=like.device),
        torch.arange(camera.width, dtype=like.dtype, device=like.device),
        indexing="ij",
    )
    return torch.stack([u.reshape(-1), v.reshape(-1)])


def _to_grid_matrix(width: int, height: int) -> np.ndarray:
    """Pixel ``(u, v)`` of a NaN-bordered map to ``grid_sample`` coordinates (align_corners=True)."""
    # The border shifts pixels by +1; the padded map spans 0 .. size + 1.
    sx, sy = 2.0 / max(width - 1, 1), 2.0 / max(height - 1, 1)
    return np.array([[sx, 0.0, sx - 1.0], [0.0, sy, sy - 1.0], [0.0, 0.0, 1.0]])


def _round_trip_matrices(
    ref_cam: Camera, src_cams: Sequence[Camera], grid_size: tuple[int, int]
) -> tuple[np.ndarray, np.ndarray]:
    """Float64 matrices of the round trip, per source.

    ``forward (S, 3, 4)``: reference ``(u d, v d, d, 1)`` to ``(g_x z, g_y z, z)`` in the source, with
    ``g`` the grid_sample coordinates and ``z`` the source depth. ``backward (S, 3, 4)``: source
    ``(g_x z, g_y z, z, 1)`` to reference ``(u' d', v' d', d')`` (so ``backward[:, :, :3] @ (g_x, g_y, 1)``
    times ``z`` plus ``backward[:, :, 3]``).
    """
    to_grid = _to_grid_matrix(*grid_size)
    ref_inverse = np.eye(4)
    ref_inverse[:3, :3] = np.linalg.inv(ref_cam.K)
    forward, backward = [], []
    for cam in src_cams:
        rotation = cam.R @ ref_cam.R.T
        relative = np.eye(4)
        relative[:3, :3], relative[:3, 3] = rotation, cam.t - rotation @ ref_cam.t
        src_to_grid = np.eye(4)
        src_to_grid[:3, :3] = to_grid @ cam.K
        pixels_forward = src_to_grid @ relative @ ref_inverse
        forward.append(pixels_forward[:3])
        backward.append(np.linalg.inv(pixels_forward)[:3])
    return np.stack(forward), np.stack(backward)


class RoundTrip(NamedTuple):
    """Per source ``(S, H*W)``: the round trip's depth and errors, and the forward gap; NaN where invalid."""

    depth: torch.Tensor
    pixel_error: torch.Tensor
    relative_error: torch.Tensor
    source_gap: torch.Tensor
    """``(d_s(q) - z) / z``: the source's depth at ``q`` beyond the reference point's depth ``z`` there."""


#: Reference pixels per block of the round trip and the rule (whole rows; 8K to 256K took the same
#: time at 1600x1200, one block of the whole image twice as long): the temporaries (about 30 planes of
#: ``sources x block`` floats) stay a few MB per source instead of growing with the image.
ROUND_TRIP_BLOCK_PIXELS = 1 << 15


def _round_trip(ref_depth: torch.Tensor, ref_cam: Camera, sources: SourceStack,
                block_pixels: int = ROUND_TRIP_BLOCK_PIXELS) -> RoundTrip:
    """``(S, H*W)`` reprojected depths, pixel errors, relative depth errors and source gaps; NaN where invalid.

    Computed in blocks of whole reference rows (:func:`_round_trip_blocks`) written into the four
    outputs, so that the temporaries stay small; every pixel's arithmetic is the same as in one block.
    """
    count, (height, width) = len(sources.cameras), ref_depth.shape
    outputs = RoundTrip(*(torch.empty(count, height * width, dtype=ref_depth.dtype, device=ref_depth.device)
                          for _ in RoundTrip._fields))
    for first, last, block in _round_trip_blocks(ref_depth, ref_cam, sources, block_pixels):
        for output, values in zip(outputs, block):
            output[:, first * width : last * width] = values
    return outputs


def _round_trip_blocks(ref_depth: torch.Tensor, ref_cam: Camera, sources: SourceStack,
                       block_pixels: int = ROUND_TRIP_BLOCK_PIXELS) -> Iterator[tuple[int, int, RoundTrip]]:
    """The round trip of reference rows ``first .. last - 1`` at a time (``block_pixels`` pixels, one row at
    least): ``(first, last, RoundTrip of (S, (last - first) * W))``."""
    check_depth_matches_camera(ref_depth, ref_cam, "reference view")
    height, width = ref_depth.shape
    depth = ref_depth.reshape(-1)
    depth = torch.where(valid_depth_mask(depth), depth, torch.zeros_like(depth))  # 0: fails at the end
    grid_size = (sources.samples.shape[-1], sources.samples.shape[-2])
    matrices = tuple(
        torch.as_tensor(m, dtype=ref_depth.dtype, device=ref_depth.device)
        for m in _round_trip_matrices(ref_cam, sources.cameras, grid_size)
    )
    rows = max(1, block_pixels // max(width, 1))
    for first in range(0, height, rows):
        last = min(height, first + rows)
        yield first, last, _round_trip_rows(depth[first * width : last * width], first, last, width, sources, matrices)


def _round_trip_rows(depth: torch.Tensor, first: int, last: int, width: int, sources: SourceStack,
                     matrices: tuple[torch.Tensor, torch.Tensor]) -> RoundTrip:
    """The round trip of reference rows ``first .. last - 1`` (``depth``: their ``(rows*W,)`` depths, 0
    where invalid); planar layout throughout (one contiguous ``(S, n)`` plane per coordinate)."""
    count = len(sources.cameras)
    forward, backward = matrices
    v, u = torch.meshgrid(torch.arange(first, last, dtype=depth.dtype, device=depth.device),
                          torch.arange(width, dtype=depth.dtype, device=depth.device), indexing="ij")
    pixels = torch.stack([u.reshape(-1), v.reshape(-1)])

    # Reference pixels into every source at once: planes (g_x z, g_y z, z) per source.
    scaled = torch.cat([pixels * depth, depth.unsqueeze(0), torch.ones_like(depth).unsqueeze(0)])  # (4, n)
    projected = (forward.reshape(count * 3, 4) @ scaled).view(count, 3, -1)
    z = projected[:, 2]
    inverse_z = z.clamp_min(1e-20).reciprocal_()  # finite even behind the camera (rejected below)
    grid = torch.empty_like(projected)  # planes (g_x, g_y, 1)
    torch.mul(projected[:, 0], inverse_z, out=grid[:, 0])
    torch.mul(projected[:, 1], inverse_z, out=grid[:, 1])
    grid[:, 2] = 1.0
    sampled = F.grid_sample(
        sources.samples,
        grid[:, :2].transpose(1, 2).reshape(count, last - first, width, 2),
        mode="bilinear",
        padding_mode="border",  # the border is NaN: anything outside the map samples NaN
        align_corners=True,
    ).view(count, -1)  # NaN wherever a tap had no depth or the point left the map
    sampled = torch.where(z > 0, sampled, torch.full_like(sampled[:1, :1], math.nan))

    # > 0 where the source's surface lies beyond the reference point (the source sees through it).
    source_gap = (sampled - z).mul_(inverse_z)

    # Back with the sampled depth: reference planes (u' d', v' d', d').
    back = torch.addcmul(backward[:, :, 3:], backward[:, :, :3] @ grid, sampled.unsqueeze(1))
    reprojected_depth = back[:, 2]
    inverse_depth = reprojected_depth.reciprocal()
    offset_u = torch.addcmul(-pixels[0], back[:, 0], inverse_depth)
    offset_v = torch.addcmul(-pixels[1], back[:, 1], inverse_depth)
    pixel_error = torch.hypot(offset_u, offset_v)
    relative_error = (reprojected_depth - depth).abs_().div_(depth)  # inf / NaN where depth was 0
    return RoundTrip(reprojected_depth, pixel_error, relative_error, source_gap)


def reproject(ref_depth: torch.Tensor, ref_cam: Camera, sources: SourceStack) -> Reprojection:
    """The reference -> source -> reference round trip of every reference pixel, all sources at once."""
    trip = _round_trip(ref_depth, ref_cam, sources)
    shape = (len(sources.cameras), *ref_depth.shape)
    valid = torch.isfinite(trip.pixel_error) & torch.isfinite(trip.relative_error) & (trip.depth > 0)
    return Reprojection(*(t.reshape(shape) for t in trip), valid.reshape(shape))


def required_levels(pixel_error: torch.Tensor, relative_error: torch.Tensor, thresholds: Thresholds) -> torch.Tensor:
    """Per source: the source agrees at level ``i`` exactly when ``i > required`` (NaN: never).

    ``required = max(pixel_error / pixel_factor, relative_error / depth_factor)``.
    """
    required = pixel_error / thresholds.pixel
    return torch.maximum(required, relative_error / thresholds.depth, out=required)


def agreement_counts(
    required: torch.Tensor, depths: torch.Tensor, max_level: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """Cumulative agreement per level: ``(max_level, ...)`` counts and depth sums.

    Row ``k`` holds, per pixel, how many sources agree at level ``k + 1`` (``required < k + 1``) and
    the sum of their reprojected depths. Non-finite ``required`` never agrees.
    """
    bins = torch.nan_to_num(required, nan=max_level, posinf=max_level).clamp_(max=max_level).long()
    shape = (max_level + 1, *required.shape[1:])
    counts = torch.zeros(shape, dtype=required.dtype, device=required.device)
    counts.scatter_add_(0, bins, torch.ones_like(required))
    sums = torch.zeros(shape, dtype=depths.dtype, device=depths.device)
    sums.scatter_add_(0, bins, depths)  # non-finite depths only reach the unread last row
    return _running_sum(counts)[:max_level], _running_sum(sums)[:max_level]


def _running_sum(rows: torch.Tensor) -> torch.Tensor:
    """``rows.cumsum_(0)`` as one in-place add per row (the same sums in the same order; on the CPU
    ``cumsum`` along the outer dimension of large planes is several times slower)."""
    for index in range(1, rows.shape[0]):
        rows[index] += rows[index - 1]
    return rows


def opposed_mask(source_gap: torch.Tensor, thresholds: Thresholds, options: FilterOptions) -> torch.Tensor:
    """Per pixel: some source sees a surface beyond the pixel's point by more than the loosest level's
    depth tolerance (``max(levels) * depth_factor``), i.e. looks through where the point would be.

    ``source_gap`` is ``(S, ...)`` (NaN: no sample, never opposes).
    """
    tolerance = thresholds.depth * max(options.levels)
    return (source_gap > tolerance).any(0)


def select_level(counts: torch.Tensor, options: FilterOptions, opposed: torch.Tensor | None = None) -> torch.Tensor:
    """Per pixel the level >= 1 used for averaging (see ``average_level``), 0 where none passes.

    Level ``i`` passes when ``counts[i - 1] >= i`` (at least ``i`` sources agree at level ``i``); with
    fewer than ``i`` sources it never does. With ``level_one="unopposed"`` level 1 passes only where
    ``opposed`` (bool, per pixel; None: nowhere) is False. Level 0 is :func:`level_zero_mask`'s.
    """
    levels = torch.tensor(counted_levels(options), dtype=torch.int64, device=counts.device)
    shape = (-1, *([1] * (counts.ndim - 1)))
    passes = counts[levels - 1] >= levels.to(counts.dtype).view(shape)  # (L, ...)
    if opposed is not None and options.level_one == "unopposed" and int(levels[0]) == 1:
        passes[0] &= ~opposed
    if options.average_level == "loosest":
        return torch.where(passes, levels.view(shape), 0).amax(0)
    beyond = int(levels[-1]) + 1
    strictest = torch.where(passes, levels.view(shape), beyond).amin(0)
    return torch.where(strictest == beyond, 0, strictest)


def counted_levels(options: FilterOptions) -> tuple[int, ...]:
    """The levels that need agreeing sources (all but level 0)."""
    return tuple(i for i in options.levels if i >= 1)


#: The window of :func:`image_contrast`, in pixels on each side.
CONTRAST_WINDOW = 5


def image_contrast(image: np.ndarray | torch.Tensor, like: torch.Tensor, engine: Engine = "auto") -> torch.Tensor:
    """``(H, W)`` standard deviation of an image's grey levels (``(H, W)`` grey, or the mean of an ``(H, W,
    C)`` image's first three channels, as the image holds them: 0-255 for uint8) over the
    :data:`CONTRAST_WINDOW` x :data:`CONTRAST_WINDOW` pixels around each pixel (the border replicated),
    as ``like``'s dtype on its device. The compiled engine takes ``(H, W, 3+)`` uint8 images on the CPU
    (and sums in integers); any other image goes through the eager code."""
    if isinstance(image, torch.Tensor) and image.device.type == "cpu" and image.dtype == torch.uint8:
        image = image.numpy()
    if (isinstance(image, np.ndarray) and image.dtype == np.uint8 and image.ndim == 3 and image.shape[2] >= 3
            and use_compiled(engine, like)):
        from aarmvs.pipeline.fusion import compiled

        return compiled.image_contrast(image, CONTRAST_WINDOW).to(like.dtype)
    values = image if isinstance(image, torch.Tensor) else torch.from_numpy(np.array(image, dtype=np.float32))
    values = values.to(device=like.device, dtype=torch.float32)
    grey = values if values.ndim == 2 else values[..., :3].mean(-1)
    grey = (grey - grey.mean())[None, None]  # centred: the squares stay small in float32
    pad = CONTRAST_WINDOW // 2
    padded = F.pad(grey, (pad, pad, pad, pad), mode="replicate")
    mean = F.avg_pool2d(padded, CONTRAST_WINDOW, stride=1)
    mean_square = F.avg_pool2d(padded * padded, CONTRAST_WINDOW, stride=1)
    return (mean_square - mean * mean).clamp_(min=0).sqrt_()[0, 0].to(like.dtype)


def level_zero_mask(ref_depth: torch.Tensor, confidence: torch.Tensor | None, opposed: torch.Tensor | None,
                    options: FilterOptions, contrast: torch.Tensor | None = None) -> torch.Tensor:
    """Per pixel: level 0 passes (a valid depth whose confidence is at least ``level_zero_confidence``,
    no source opposing it, and the reference image's :func:`image_contrast` at least
    ``level_zero_contrast``). False everywhere when ``levels`` lacks 0, when there is no confidence map,
    or when the contrast test is on and there is no ``contrast`` map."""
    texture_test = options.level_zero_contrast > 0
    if 0 not in options.levels or confidence is None or (texture_test and contrast is None):
        return torch.zeros_like(ref_depth, dtype=torch.bool)
    passes = valid_depth_mask(ref_depth) & (confidence.to(ref_depth) >= options.level_zero_confidence)
    if texture_test:
        passes &= contrast.to(ref_depth) >= options.level_zero_contrast
    return passes if opposed is None else passes & ~opposed


def consistency_from_errors(
    ref_depth: torch.Tensor,
    reprojected_depth: torch.Tensor,
    pixel_error: torch.Tensor,
    relative_error: torch.Tensor,
    options: FilterOptions,
    thresholds: Thresholds | None = None,
    source_gap: torch.Tensor | None = None,
    confidence: torch.Tensor | None = None,
    contrast: torch.Tensor | None = None,
) -> ConsistencyResult:
    """Applies the level rule to per-source errors ``(S, H, W)`` (NaN: invalid) and averages depths.

    ``thresholds``: the factors per level (default: :func:`fixed_thresholds` of the options).
    ``source_gap`` ``(S, H, W)``: what :func:`opposed_mask` needs for the unopposed levels 1 and 0 (None:
    no source opposes). ``confidence`` and ``contrast`` ``(H, W)``: what level 0 needs
    (:func:`level_zero_mask`).
    """
    thresholds = thresholds if thresholds is not None else fixed_thresholds(options)
    required = required_levels(pixel_error, relative_error, thresholds)
    counts, sums = agreement_counts(required, reprojected_depth, max(options.levels))
    if options.level_one_factor != 1.0:  # level 1's one source may agree more loosely than 1x the factors
        within = required < options.level_one_factor  # NaN: never
        counts[0] = within.sum(0).to(counts.dtype)
        sums[0] = torch.where(within, reprojected_depth, torch.zeros_like(reprojected_depth)).sum(0)
    opposed = None if source_gap is None else opposed_mask(source_gap, thresholds, options)
    level = select_level(counts, options, opposed)
    agreed = level > 0
    index = (level - 1).clamp_(min=0).unsqueeze(0)
    n_agreeing = torch.where(agreed, counts.gather(0, index)[0], torch.zeros_like(counts[0])).long()
    averaged = (ref_depth + sums.gather(0, index)[0]) / (1 + n_agreeing).to(ref_depth.dtype)
    mask = agreed | level_zero_mask(ref_depth, confidence, opposed, options, contrast)
    return ConsistencyResult(mask, torch.where(agreed, averaged, ref_depth), n_agreeing, thresholds)


def geometric_consistency(
    ref_depth: torch.Tensor,
    ref_cam: Camera,
    src_depths: Sequence[torch.Tensor] | torch.Tensor,
    src_cams: Sequence[Camera],
    options: FilterOptions | None = None,
    resolution: DepthResolution | None = None,
    confidence: torch.Tensor | None = None,
    contrast: torch.Tensor | None = None,
) -> ConsistencyResult:
    """The dynamic geometric test of one reference view against its sources (batched in one call).

    ``ref_depth`` is ``(H, W)``; ``src_depths`` a sequence of ``(H_s, W_s)`` maps (or an ``(S, H, W)``
    tensor), each with its camera at that map's resolution. All sources given are used (the caller
    picks the first ``max_sources``). 0 / NaN depths mean "no depth" and never pass. With the
    reference's ``resolution`` the factors follow it (:func:`resolution_thresholds`); with its
    ``confidence`` map (and its image's :func:`image_contrast`) level 0 may pass.
    """
    options = (options or FilterOptions()).validate()
    if len(src_depths) != len(src_cams):
        raise ValueError(f"{len(src_depths)} source depth maps but {len(src_cams)} cameras")
    for index, (depth, camera) in enumerate(zip(src_depths, src_cams)):
        check_depth_matches_camera(depth, camera, f"source {index}")
    sources = stack_sources([depth_samples(d.to(ref_depth)) for d in src_depths], src_cams)
    return consistency_for_sources(ref_depth, ref_cam, sources, options,
                                   resolution_thresholds(options, resolution, ref_depth), confidence, contrast)


def consistency_for_sources(
    ref_depth: torch.Tensor, ref_cam: Camera, sources: SourceStack, options: FilterOptions,
    thresholds: Thresholds | None = None, confidence: torch.Tensor | None = None,
    contrast: torch.Tensor | None = None, block_pixels: int = ROUND_TRIP_BLOCK_PIXELS,
    engine: Engine = "auto",
) -> ConsistencyResult:
    """:func:`geometric_consistency` on a prepared :class:`SourceStack` (options already validated);
    ``confidence`` (the reference's map) and ``contrast`` (its image's) let level 0 pass.

    The rule is applied per block of reference rows (each pixel's outcome depends on that pixel alone),
    so the per-source planes never exist for the whole image at once; only measured thresholds, which
    need every pixel's errors first, compute the whole round trip before the rule. ``engine``: see
    :func:`use_compiled` (``compiled`` is the per-pixel numba pass of :mod:`.compiled`).
    """
    if not sources.cameras:
        check_depth_matches_camera(ref_depth, ref_cam, "reference view")
        kept = level_zero_mask(ref_depth, confidence, None, options, contrast)
        return ConsistencyResult(kept, ref_depth.clone(), torch.zeros_like(ref_depth, dtype=torch.int64), thresholds)
    count, (height, width) = len(sources.cameras), ref_depth.shape
    thresholds = thresholds if thresholds is not None else fixed_thresholds(options)
    if use_compiled(engine, ref_depth) and options.thresholds == "resolution":
        from aarmvs.pipeline.fusion import compiled

        check_depth_matches_camera(ref_depth, ref_cam, "reference view")
        grid_size = (sources.samples.shape[-1], sources.samples.shape[-2])
        matrices = _round_trip_matrices(ref_cam, sources.cameras, grid_size)
        mask, fused_depth, n_agreeing = compiled.consistency(ref_depth, sources.samples, matrices, thresholds,
                                                             options, confidence, contrast)
        return ConsistencyResult(mask, fused_depth, n_agreeing, thresholds)
    if options.thresholds == "measured":
        shape = (count, height, width)
        trip = RoundTrip(*(t.view(shape) for t in _round_trip(ref_depth, ref_cam, sources)))
        thresholds = measured_thresholds(thresholds, trip.pixel_error, trip.relative_error, options)
        rows = max(1, block_pixels // max(width, 1))
        blocks = ((first, min(height, first + rows), RoundTrip(*(t[:, first : first + rows] for t in trip)))
                  for first in range(0, height, rows))
    else:
        blocks = ((first, last, RoundTrip(*(t.view(count, last - first, width) for t in block)))
                  for first, last, block in _round_trip_blocks(ref_depth, ref_cam, sources, block_pixels))
    mask = torch.empty_like(ref_depth, dtype=torch.bool)
    fused_depth = torch.empty_like(ref_depth)
    n_agreeing = torch.empty_like(ref_depth, dtype=torch.int64)
    for first, last, block in blocks:
        part = consistency_from_errors(ref_depth[first:last], block.depth, block.pixel_error, block.relative_error,
                                       options, _rows_of(thresholds, first, last), block.source_gap,
                                       *(None if m is None else m[first:last] for m in (confidence, contrast)))
        mask[first:last], fused_depth[first:last], n_agreeing[first:last] = part.mask, part.fused_depth, part.n_agreeing
    return ConsistencyResult(mask, fused_depth, n_agreeing, thresholds)


#: Which code filters and fuses: ``compiled`` (numba, CPU tensors only), ``eager`` (torch, any device), or
#: ``auto`` (compiled for CPU tensors, eager on other devices).
Engine = Literal["auto", "compiled", "eager"]


def use_compiled(engine: Engine, like: torch.Tensor) -> bool:
    """Whether ``engine`` runs the compiled CPU path for tensors like ``like`` (``compiled`` on a
    non-CPU tensor is an error)."""
    if engine not in ("auto", "compiled", "eager"):
        raise ValueError(f"engine must be 'auto', 'compiled' or 'eager', got {engine!r}")
    on_cpu = like.device.type == "cpu"
    if engine == "compiled" and not on_cpu:
        raise ValueError(f"the compiled engine runs on the CPU; the tensors are on {like.device}")
    return engine == "compiled" or (engine == "auto" and on_cpu)


def _rows_of(thresholds: Thresholds, first: int, last: int) -> Thresholds:
    """The factors of reference rows ``first .. last - 1`` (numbers stay numbers)."""
    return Thresholds(*(value[first:last] if isinstance(value, torch.Tensor) else value for value in thresholds))
