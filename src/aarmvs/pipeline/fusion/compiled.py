"""The compiled CPU path of filtering and fusion (numba): each reference row once through a few loops that
stay in cache, instead of ~40 tensor passes over 32K-pixel blocks.

:func:`consistency` does what :func:`aarmvs.pipeline.fusion.filtering.consistency_for_sources` does for
the thresholds rule ``resolution`` (the round trip through every source, the level rule, the fused
depth), :func:`view_points` what :func:`aarmvs.pipeline.fusion.fuse._fuse_view` does after it (the
kept pixels' world points, normals and colours), and :func:`image_contrast` level 0's texture test, for
CPU tensors. The eager tensor code stays the plain path (and the only one on CUDA);
``tests/pipeline/fusion/test_compiled.py`` holds the two equal on generated scenes: the masks and counts
exactly (a pixel within float32 rounding of a level's limit may fall on either side of it), the depths
and points within float32 rounding (the round trip's 3x4 products and the agreeing
depths are summed in another order; at a depth discontinuity the bilinear sample's slope turns the grid
coordinate's last bit into a visible difference for a few pixels), the contrast within 2e-3 grey levels
(the compiled sums are exact integers).

Each pixel's outcome depends on that pixel (and, for normals, its four neighbours) alone, so the
rows are split into blocks that :data:`THREADS` threads work through (the kernels release the GIL):
the eager path's small tensor operations on 32K-pixel blocks keep one core busy, these keep both.
Kernels are compiled on first use and cached on disk (:mod:`aarmvs.model.engines.kernel_cache`).
"""

from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import torch

from aarmvs.model.engines.kernel_cache import use_cache_folder

use_cache_folder()

from numba import njit  # noqa: E402  (after the cache folder is set)

if TYPE_CHECKING:
    from aarmvs.geometry.camera import Camera
    from aarmvs.pipeline.fusion.filtering import Thresholds
    from aarmvs.pipeline.fusion.options import FilterOptions

#: The marker name of these kernels in the cache (:func:`aarmvs.model.engines.kernel_cache.will_compile`).
KERNELS = "fusion"
#: Their source, which names the marker.
SOURCE = Path(__file__)
#: About how long a first run compiles them, wall seconds (14-20 CPU s on a 2-core AMD EPYC 7551, Zen 1).
COMPILE_SECONDS = 15.0

_JIT = dict(fastmath={"contract", "arcp", "nsz"}, boundscheck=False, error_model="numpy", cache=True, nogil=True)
#: Reference rows per block handed to a thread (small enough that two threads stay balanced where the
#: surface covers only part of the image).
BLOCK_ROWS = 32


#: Threads the kernels use inside :func:`kernel_threads` (None: torch's intra-op thread count).
_THREADS: int | None = None


def threads() -> int:
    """Threads the kernels use: torch's intra-op thread count (``torch.set_num_threads``), as it was when
    :func:`kernel_threads` was entered."""
    return max(1, _THREADS if _THREADS is not None else torch.get_num_threads())


@contextmanager
def kernel_threads():
    """Within: the kernels keep torch's thread count and torch runs on one thread. The tensor operations
    between the kernels are small, and torch's OpenMP workers spin-waiting after each one take a core
    from the kernels' threads (10 views at 1600x1200, 2 kernel threads, loaded machine: 11.1 process CPU
    s with torch on 2 threads, 8.9-9.2 with torch on one)."""
    global _THREADS
    before, outer = torch.get_num_threads(), _THREADS
    _THREADS = threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        _THREADS = outer
        torch.set_num_threads(before)


def _over_row_blocks(height: int, work) -> None:
    """``work(first, last)`` for every block of :data:`BLOCK_ROWS` rows, on :func:`threads` threads."""
    blocks = [(first, min(height, first + BLOCK_ROWS)) for first in range(0, height, BLOCK_ROWS)]
    count = min(threads(), len(blocks))
    if count <= 1:
        for first, last in blocks:
            work(first, last)
        return
    with ThreadPoolExecutor(count) as pool:
        for _ in pool.map(lambda block: work(*block), blocks):
            pass


def _plane(value: float | torch.Tensor, height: int, width: int) -> np.ndarray:
    """A per-pixel factor as a float32 ``(H, W)`` array, or a number as a ``(1, 1)`` one (the kernels
    read ``[0, 0]`` of a ``(1, 1)`` array for every pixel)."""
    if isinstance(value, torch.Tensor):
        return np.ascontiguousarray(value.detach().to(torch.float32).cpu().numpy()).reshape(height, width)
    return np.full((1, 1), value, np.float32)


@njit(**_JIT)
def _source_row(v, depth, samples, source, forward, backward, pixel_factor, depth_factor, max_level,
                grid_x, grid_y, source_z, inverse_z, corner, east, south, required, reprojected, opposed):
    """One source's round trip of one reference row (``v``: its index, ``depth``, ``pixel_factor`` and
    ``depth_factor``: its values), with the arithmetic of :mod:`aarmvs.pipeline.fusion.filtering` in
    float32: per column the level the source needs (``required``: inf where it agrees nowhere), its
    reprojected depth, and ``opposed`` set where it sees a surface beyond the point. Three loops: the
    projection and the way back vectorise, the bilinear gather between them does not."""
    padded_height, padded_width = samples.shape[1], samples.shape[2]
    x_scale = np.float32(padded_width - 1) * np.float32(0.5)
    y_scale = np.float32(padded_height - 1) * np.float32(0.5)
    x_top, y_top = np.float32(padded_width - 1), np.float32(padded_height - 1)
    nan, inf = np.float32(np.nan), np.float32(np.inf)
    f = forward[source]
    b = backward[source]
    width = depth.shape[0]
    for column in range(width):
        d = depth[column]
        u = np.float32(column)
        ud, vd = u * d, v * d
        px = f[0, 0] * ud + f[0, 1] * vd + f[0, 2] * d + f[0, 3]
        py = f[1, 0] * ud + f[1, 1] * vd + f[1, 2] * d + f[1, 3]
        z = f[2, 0] * ud + f[2, 1] * vd + f[2, 2] * d + f[2, 3]
        inverse = np.float32(1) / max(z, np.float32(1e-20))
        gx, gy = px * inverse, py * inverse
        grid_x[column], grid_y[column] = gx, gy
        source_z[column], inverse_z[column] = z, inverse
        # grid_sample's pixel of (g_x, g_y): bilinear, align_corners=True, border padding (the border is
        # NaN, so a clamped coordinate samples NaN)
        # (NaN, from extreme depths overflowing, goes to the NaN border too: an index from NaN would read
        # outside the maps)
        ix, iy = (gx + np.float32(1)) * x_scale, (gy + np.float32(1)) * y_scale
        ix = min(ix, x_top) if ix >= np.float32(0) else np.float32(0)
        iy = min(iy, y_top) if iy >= np.float32(0) else np.float32(0)
        x0 = min(np.int32(ix), np.int32(padded_width - 2))
        y0 = min(np.int32(iy), np.int32(padded_height - 2))
        corner[column] = y0 * np.int32(padded_width) + x0
        east[column], south[column] = ix - np.float32(x0), iy - np.float32(y0)
    maps = samples[source].reshape(-1)
    for column in range(width):
        top, right, down = corner[column], east[column], south[column]
        left, up = np.float32(1) - right, np.float32(1) - down
        sampled = (maps[top] * left * up + maps[top + 1] * right * up
                   + maps[top + padded_width] * left * down + maps[top + padded_width + 1] * right * down)
        reprojected[column] = sampled if source_z[column] > 0 else nan
    for column in range(width):
        d = depth[column]
        sampled, z, inverse = reprojected[column], source_z[column], inverse_z[column]
        opposed[column] |= (sampled - z) * inverse > depth_factor[column] * np.float32(max_level)  # NaN: never
        gx, gy = grid_x[column], grid_y[column]
        bx = (b[0, 0] * gx + b[0, 1] * gy + b[0, 2]) * sampled + b[0, 3]
        by = (b[1, 0] * gx + b[1, 1] * gy + b[1, 2]) * sampled + b[1, 3]
        bz = (b[2, 0] * gx + b[2, 1] * gy + b[2, 2]) * sampled + b[2, 3]
        inverse_depth = np.float32(1) / bz
        offset_u = bx * inverse_depth - np.float32(column)
        offset_v = by * inverse_depth - v
        pixel_units = np.sqrt(offset_u * offset_u + offset_v * offset_v) / pixel_factor[column]
        depth_units = abs(bz - d) / d / depth_factor[column]
        units = max(pixel_units, depth_units)
        required[column] = units if pixel_units == pixel_units and depth_units == depth_units else inf
        reprojected[column] = bz


@njit(**_JIT)
def _consistency_rows(first, last, depth, samples, forward, backward, pixel_factor, depth_factor,
                      confidence, contrast, levels, max_level, level_one_factor, unopposed_one, loosest,
                      zero_confidence, zero_contrast, zero_test, contrast_test, mask, fused, agreeing):
    """The round trip and the level rule of reference rows ``first .. last - 1``: each source's round trip
    of a row (:func:`_source_row`), then per pixel the agreeing sources' counts and depth sums per
    level, the level chosen, the fused depth."""
    count, width = samples.shape[0], depth.shape[1]
    required = np.empty((count, width), np.float32)
    reprojected = np.empty((count, width), np.float32)
    grid_x, grid_y = np.empty(width, np.float32), np.empty(width, np.float32)
    source_z, inverse_z = np.empty(width, np.float32), np.empty(width, np.float32)
    corner = np.empty(width, np.int32)
    east, south = np.empty(width, np.float32), np.empty(width, np.float32)
    clean_depth = np.empty(width, np.float32)
    opposed = np.empty(width, np.bool_)
    pixel_row = np.full(width, pixel_factor[0, 0], np.float32)
    depth_row = np.full(width, depth_factor[0, 0], np.float32)
    chosen = np.empty(width, np.int64)
    agreeing_row, fused_row = np.empty(width, np.float32), np.empty(width, np.float32)
    for row in range(first, last):
        if pixel_factor.shape[0] > 1:
            pixel_row[:] = pixel_factor[row]
        if depth_factor.shape[0] > 1:
            depth_row[:] = depth_factor[row]
        for column in range(width):
            d = depth[row, column]
            clean_depth[column] = d if d > 0 and d < np.inf else np.float32(0)  # 0: agrees nowhere
        opposed[:] = False
        for source in range(count):
            _source_row(np.float32(row), clean_depth, samples, source, forward, backward, pixel_row, depth_row,
                        max_level, grid_x, grid_y, source_z, inverse_z, corner, east, south, required[source],
                        reprojected[source],
                        opposed)
        _level_rule(clean_depth, required, reprojected, opposed, levels, level_one_factor, unopposed_one, loosest,
                    chosen, agreeing_row, fused_row)
        for column in range(width):
            fused[row, column] = fused_row[column] if chosen[column] > 0 else depth[row, column]
            agreeing[row, column] = np.int64(agreeing_row[column])
            zero = (zero_test and clean_depth[column] > 0 and not opposed[column]
                    and confidence[row, column] >= zero_confidence
                    and (not contrast_test or contrast[row, column] >= zero_contrast))
            mask[row, column] = chosen[column] > 0 or zero


@njit(**_JIT)
def _level_rule(depth, required, reprojected, opposed, levels, level_one_factor, unopposed_one, loosest,
                chosen, agreeing, fused):
    """The level rule of one row, column by column in vectorisable loops: ``chosen`` the level passed (the
    loosest or the strictest; 0: none), ``agreeing`` how many sources it averaged, ``fused`` the mean
    depth (where ``chosen`` > 0). Level ``i`` passes where at least ``i`` sources need less than ``i``
    (level 1: ``level_one_factor``) and, for an unopposed level 1, no source opposes."""
    count, width = required.shape
    chosen[:] = 0
    for step in range(len(levels)):
        level = levels[step] if loosest else levels[len(levels) - 1 - step]  # the last one passing wins
        limit = level_one_factor if level == 1 else np.float32(level)
        agreeing[:] = 0
        for source in range(count):
            for column in range(width):
                agreeing[column] += np.float32(1) if required[source, column] < limit else np.float32(0)
        blocked = level == 1 and unopposed_one
        for column in range(width):
            passes = agreeing[column] >= level and not (blocked and opposed[column])
            chosen[column] = level if passes else chosen[column]
    limits = fused  # the chosen level's limit per column, then the depth sums
    for column in range(width):
        level = chosen[column]
        limits[column] = level_one_factor if level == 1 else np.float32(level)  # 0: no source is below
    agreeing[:] = 0
    sums = np.zeros(width, np.float32)
    for source in range(count):
        for column in range(width):
            below = required[source, column] < limits[column]
            agreeing[column] += np.float32(1) if below else np.float32(0)
            sums[column] += reprojected[source, column] if below else np.float32(0)
    for column in range(width):
        fused[column] = (depth[column] + sums[column]) / (np.float32(1) + agreeing[column])


def consistency(ref_depth: torch.Tensor, samples: torch.Tensor, matrices: tuple[np.ndarray, np.ndarray],
                thresholds: Thresholds, options: FilterOptions, confidence: torch.Tensor | None,
                contrast: torch.Tensor | None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(mask, fused_depth, n_agreeing)`` of one reference view against its ``(S, 1, H + 2, W + 2)``
    NaN-bordered source ``samples`` (float64 round-trip matrices, as
    :func:`aarmvs.pipeline.fusion.filtering._round_trip_matrices` gives them), all on the CPU."""
    height, width = ref_depth.shape
    depth = np.ascontiguousarray(ref_depth.detach().to(torch.float32).numpy())
    source_maps = np.ascontiguousarray(samples[:, 0].numpy())
    forward, backward = (np.ascontiguousarray(m, np.float32) for m in matrices)
    pixel_factor = _plane(thresholds.pixel, height, width)
    depth_factor = _plane(thresholds.depth, height, width)
    counted = np.array([level for level in options.levels if level >= 1], np.int64)
    contrast_test = options.level_zero_contrast > 0
    zero_test = 0 in options.levels and confidence is not None and (contrast is not None or not contrast_test)
    dummy = np.zeros((1, 1), np.float32)
    confidence_map = dummy if confidence is None else np.ascontiguousarray(confidence.to(torch.float32).numpy())
    contrast_map = dummy if contrast is None else np.ascontiguousarray(contrast.to(torch.float32).numpy())
    mask = np.empty((height, width), np.bool_)
    fused = np.empty((height, width), np.float32)
    agreeing = np.empty((height, width), np.int64)
    arguments = (depth, source_maps, forward, backward, pixel_factor, depth_factor, confidence_map, contrast_map,
                 counted, int(max(options.levels)), np.float32(options.level_one_factor),
                 options.level_one == "unopposed", options.average_level == "loosest",
                 np.float32(options.level_zero_confidence), np.float32(options.level_zero_contrast),
                 zero_test, contrast_test, mask, fused, agreeing)
    _over_row_blocks(height, lambda first, last: _consistency_rows(first, last, *arguments))
    return torch.from_numpy(mask), torch.from_numpy(fused), torch.from_numpy(agreeing)


@njit(**_JIT)
def _camera_row(depth, final, inverse_k, row, x, y, z, usable):
    """Camera-frame points of one row (zeros where not usable) and whether each is usable for normals
    (kept, finite, in front of the camera), as :mod:`aarmvs.geometry.normals` decides."""
    v = np.float32(row)
    zero = np.float32(0)
    for column in range(depth.shape[1]):
        u, d = np.float32(column), depth[row, column]
        px = (inverse_k[0, 0] * u + inverse_k[0, 1] * v + inverse_k[0, 2]) * d
        py = (inverse_k[1, 0] * u + inverse_k[1, 1] * v + inverse_k[1, 2]) * d
        pz = (inverse_k[2, 0] * u + inverse_k[2, 1] * v + inverse_k[2, 2]) * d
        ok = final[row, column] and np.isfinite(px) and np.isfinite(py) and np.isfinite(pz) and pz > 0
        x[column], y[column], z[column] = (px, py, pz) if ok else (zero, zero, zero)
        usable[column] = ok


@njit(**_JIT)
def _linked(usable0, usable1, z0, z1, dz, max_step):
    """1 where two neighbours are usable and their depth step is one a surface within the tilt limit
    gives (``|dz| <= max_step * min(z)``), else 0."""
    return np.float32(1) if usable0 and usable1 and abs(dz) <= max_step * min(z1, z0) else np.float32(0)


@njit(**_JIT)
def _normals_row(rows, width, max_step_u, max_step_v, normals):
    """Unit normals facing the camera of the middle row of ``rows`` (``(3, 4, W)``: x, y, z and usable of
    the rows above, at and below; the rows outside the image unusable), as
    :func:`aarmvs.geometry.normals.depth_normals`: tangents from the linked steps ahead and behind,
    their cross product, the direction to the camera where it degenerates."""
    x, y, z, usable = rows[0], rows[1], rows[2], rows[3]
    tiny, zero, one = np.float32(1e-12), np.float32(0), np.float32(1)
    for column in range(width):
        ahead, behind = min(column + 1, width - 1), max(column - 1, 0)
        cx, cy, cz, cu = x[1, column], y[1, column], z[1, column], usable[1, column] > 0
        # along u: the step to the right where linked plus the step from the left where linked
        dx, dy, dz = x[1, ahead] - cx, y[1, ahead] - cy, z[1, ahead] - cz
        link = _linked(cu, usable[1, ahead] > 0 and column + 1 < width, cz, z[1, ahead], dz, max_step_u)
        ux, uy, uz = dx * link, dy * link, dz * link
        dx, dy, dz = cx - x[1, behind], cy - y[1, behind], cz - z[1, behind]
        link = _linked(usable[1, behind] > 0 and column > 0, cu, z[1, behind], cz, dz, max_step_u)
        ux, uy, uz = ux + dx * link, uy + dy * link, uz + dz * link
        # along v: the row below, then the row above
        dx, dy, dz = x[2, column] - cx, y[2, column] - cy, z[2, column] - cz
        link = _linked(cu, usable[2, column] > 0, cz, z[2, column], dz, max_step_v)
        vx, vy, vz = dx * link, dy * link, dz * link
        dx, dy, dz = cx - x[0, column], cy - y[0, column], cz - z[0, column]
        link = _linked(usable[0, column] > 0, cu, z[0, column], cz, dz, max_step_v)
        vx, vy, vz = vx + dx * link, vy + dy * link, vz + dz * link
        nx, ny, nz = uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx
        length = np.sqrt(nx * nx + ny * ny + nz * nz)
        distance = np.sqrt(cx * cx + cy * cy + cz * cz)
        reach = max(distance, np.float32(1e-30))
        tx, ty, tz = (-cx / reach, -cy / reach, -cz / reach) if distance > 0 else (zero, zero, -one)
        span = max(length, np.float32(1e-30))
        if length <= tiny * (distance * distance):  # no tangent in some direction: towards the camera
            nx, ny, nz = tx, ty, tz
        else:
            nx, ny, nz = nx / span, ny / span, nz / span
        flip = -one if nx * cx + ny * cy + nz * cz > 0 else one
        normals[0, column], normals[1, column], normals[2, column] = nx * flip, ny * flip, nz * flip


@njit(**_JIT)
def _points_rows(first, last, depth, final, offsets, inverse_k, rotation, center, colors, with_colors,
                 max_step_u, max_step_v, points, normals, kept_colors):
    """World points, normals facing the camera (:mod:`aarmvs.geometry.normals`) and colours of the kept
    pixels of rows ``first .. last - 1``, written from ``offsets[row]`` on in row-major order."""
    height, width = depth.shape
    rows = np.zeros((4, 3, width), np.float32)  # x, y, z, usable of the rows above, at and below
    row_normals = np.empty((3, width), np.float32)
    usable = np.empty(width, np.bool_)
    for row in range(first, last):
        for slot in range(3):
            neighbour = row - 1 + slot
            if 0 <= neighbour < height:
                _camera_row(depth, final, inverse_k, neighbour, rows[0, slot], rows[1, slot], rows[2, slot], usable)
                for column in range(width):
                    rows[3, slot, column] = np.float32(1) if usable[column] else np.float32(0)
            else:
                rows[:, slot] = 0
        _normals_row(rows, width, max_step_u, max_step_v, row_normals)
        index = offsets[row]
        for column in range(width):
            if not final[row, column]:
                continue
            x, y, z = rows[0, 1, column], rows[1, 1, column], rows[2, 1, column]
            nx, ny, nz = row_normals[0, column], row_normals[1, column], row_normals[2, column]
            for axis in range(3):
                points[index, axis] = (rotation[axis, 0] * x + rotation[axis, 1] * y + rotation[axis, 2] * z
                                       + center[axis])
                normals[index, axis] = rotation[axis, 0] * nx + rotation[axis, 1] * ny + rotation[axis, 2] * nz
                if with_colors:
                    kept_colors[index, axis] = colors[row, column, axis]
            index += 1


def view_points(fused_depth: torch.Tensor, final: torch.Tensor, camera: Camera, colors: np.ndarray | None,
                max_tilt_degrees: float) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """``(points, normals, colours)`` of the ``final`` pixels of a fused depth map, world frame, in
    row-major pixel order: what :func:`aarmvs.pipeline.fusion.fuse._fuse_view` makes with
    :func:`aarmvs.geometry.normals.depth_normals` (colours None without ``colors``)."""
    depth = np.ascontiguousarray(fused_depth.detach().to(torch.float32).numpy())
    kept = np.ascontiguousarray(final.numpy())
    height = depth.shape[0]
    offsets = np.zeros(height + 1, np.int64)
    np.cumsum(np.count_nonzero(kept, axis=1), out=offsets[1:])
    total = int(offsets[-1])
    points = np.empty((total, 3), np.float32)
    normals = np.empty((total, 3), np.float32)
    kept_colors = np.empty((total, 3), np.uint8) if colors is not None else np.empty((0, 3), np.uint8)
    # Writable as well as contiguous: a read-only array (a memory map, np.asarray of an image) is another numba type.
    image = np.require(colors, np.uint8, ["C", "W"]) if colors is not None else np.zeros((1, 1, 3), np.uint8)
    slope = math.tan(math.radians(max_tilt_degrees))
    inverse_k = np.linalg.inv(camera.K).astype(np.float32)
    rotation = np.ascontiguousarray(camera.R.T, np.float32)
    center = np.asarray(camera.center, np.float32).reshape(3)
    arguments = (depth, kept, offsets, inverse_k, rotation, center, image, colors is not None,
                 np.float32(slope / abs(camera.K[0, 0])), np.float32(slope / abs(camera.K[1, 1])),
                 points, normals, kept_colors)
    _over_row_blocks(height, lambda first, last: _points_rows(first, last, *arguments))
    return points, normals, kept_colors if colors is not None else None


@njit(**_JIT)
def _contrast_rows(first, last, image, window, contrast):
    """:func:`aarmvs.pipeline.fusion.filtering.image_contrast` of rows ``first .. last - 1`` of a uint8
    image: the window sums of the channel sums ``s = r + g + b`` and of ``s^2`` in integers (exact), the
    border replicated, then ``sqrt(max(0, E[s^2] - E[s]^2)) / 3``."""
    height, width = image.shape[0], image.shape[1]
    half = window // 2
    count = window * window
    sums = np.zeros(width, np.int64)
    squares = np.zeros(width, np.int64)
    for row in range(first, last):
        sums[:] = 0
        squares[:] = 0
        for offset in range(-half, half + 1):
            source = min(max(row + offset, 0), height - 1)
            for column in range(width):
                s = np.int64(image[source, column, 0]) + np.int64(image[source, column, 1]) + np.int64(image[source, column, 2])
                sums[column] += s
                squares[column] += s * s
        for column in range(width):
            total, total_square = np.int64(0), np.int64(0)
            for offset in range(-half, half + 1):
                source = min(max(column + offset, 0), width - 1)
                total += sums[source]
                total_square += squares[source]
            variance = (count * total_square - total * total) / np.float64(count * count)  # of s, exact numerator
            contrast[row, column] = np.float32(np.sqrt(max(variance, 0.0)) / 3.0)


def image_contrast(image: np.ndarray, window: int) -> torch.Tensor:
    """The ``(H, W)`` float32 grey-level deviation over ``window`` x ``window`` pixels of an ``(H, W, 3+)``
    uint8 image (what :func:`aarmvs.pipeline.fusion.filtering.image_contrast` computes, exactly)."""
    pixels = np.require(image[..., :3], np.uint8, ["C", "W"])  # one numba type (see view_points)
    contrast = np.empty(pixels.shape[:2], np.float32)
    _over_row_blocks(pixels.shape[0], lambda first, last: _contrast_rows(first, last, pixels, window, contrast))
    return torch.from_numpy(contrast)
