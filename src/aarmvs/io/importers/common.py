"""What every importer shares: the options, depth ranges, and view selection by geometry.

Depth ranges, in order of preference:

1. the user's ``depth_min`` with ``depth_interval`` (``depth_max = depth_min + (num_depth - 1) *
   depth_interval``; ``num_depth`` is only written when given) or with ``depth_max``;
2. what the source knows: a bounding volume (IDR's unit sphere under ``scale_mat``, Middlebury's
   bounding box) gives each camera the exact depth extent of that volume, widened by
   ``depth_margin`` (default 5 %); sparse points (COLMAP) give the 1st and 99th percentile of the
   depths of the points each image sees, widened by ``depth_margin`` (default 20 %). Widening by
   ``m`` means ``near * (1 - m)`` and ``far * (1 + m)``. These ranges are written with
   ``num_depth`` planes (default 192) as the 4-number last line of the cam file.

View selection follows MVSNet's ``colmap2mvsnet``: for views ``i`` and ``j``, every 3D point seen
by both adds ``exp(-(theta - 5)^2 / (2 sigma^2))``, ``theta`` the triangulation angle in degrees
at the point, ``sigma = 1`` below 5 degrees and 10 above. The points are the sparse points with
their tracks when there are any, else points filling the bounding volume, else points along each
camera's principal ray over its depth range; a sampled point counts as seen by every camera it
projects into (inside the image, in front of the camera).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aarmvs.errors import AarmvsError
from aarmvs.geometry.camera import Camera
from aarmvs.io.importers.options import ImportOptions
from aarmvs.io.pairs import Pairs, read_pair_file
from aarmvs.io.scene import Scene, View

DEFAULT_NUM_DEPTH = 192
VOLUME_MARGIN = 0.05
SPARSE_MARGIN = 0.2
# Triangulation-angle score of colmap2mvsnet (degrees).
SCORE_ANGLE = 5.0
SCORE_SIGMA_BELOW = 1.0
SCORE_SIGMA_ABOVE = 10.0


@dataclass(frozen=True)
class DepthRange:
    """What goes on a cam file's last line."""

    depth_min: float
    depth_interval: float
    num_depth: int | None = None
    depth_max: float | None = None

    @property
    def far(self) -> float:
        """The far end (``depth_max``, or the end of ``num_depth`` planes, or None when unknown)."""
        if self.depth_max is not None:
            return self.depth_max
        return self.depth_min + (self.num_depth - 1) * self.depth_interval if self.num_depth else math.nan


def user_depth_range(options: ImportOptions) -> DepthRange:
    """The range fixed by the options (``options.has_depth_range`` must be true)."""
    if options.depth_interval is not None:
        far = None
        if options.num_depth is not None:
            far = options.depth_min + (options.num_depth - 1) * options.depth_interval
        return DepthRange(options.depth_min, options.depth_interval, options.num_depth, far)
    return range_between(options.depth_min, options.depth_max, options.num_depth or DEFAULT_NUM_DEPTH)


def range_between(near: float, far: float, num_depth: int) -> DepthRange:
    """``num_depth`` planes from ``near`` to ``far``."""
    return DepthRange(near, (far - near) / (num_depth - 1), num_depth, far)


def widened_range(near: float, far: float, margin: float, options: ImportOptions) -> DepthRange:
    """``[near (1 - margin), far (1 + margin)]`` with the options' plane count."""
    near = max(near * (1.0 - margin), 1e-3 * far)
    return range_between(near, far * (1.0 + margin), options.num_depth or DEFAULT_NUM_DEPTH)


def no_depth_range_error(source: Path, why: str) -> AarmvsError:
    return AarmvsError(
        f"no depth range known for {source} ({why}): pass --depth-min and --depth-max (or --depth-interval)"
    )


# View selection ------------------------------------------------------------------------------------------
def triangulation_scores(
    centers: np.ndarray, points: np.ndarray, visible: np.ndarray, chunk: int = 4096
) -> np.ndarray:
    """``(N, N)`` colmap2mvsnet scores from points ``(P, 3)`` and their visibility ``(P, N)`` bool."""
    count = len(centers)
    scores = np.zeros((count, count))
    for i in range(count):
        seen = np.flatnonzero(visible[:, i])
        for start in range(0, len(seen), chunk):
            rows = seen[start : start + chunk]
            scores[i] += _angle_weights(centers, i, points[rows], visible[rows])
    np.fill_diagonal(scores, 0.0)
    return scores


def _angle_weights(centers: np.ndarray, i: int, points: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """Summed angle weights between camera ``i`` and every camera, over points seen by ``i``."""
    to_i = centers[i] - points
    to_i /= np.linalg.norm(to_i, axis=1, keepdims=True)
    to_all = centers[None, :, :] - points[:, None, :]
    to_all /= np.linalg.norm(to_all, axis=2, keepdims=True)
    cosine = np.clip(np.einsum("pc,pnc->pn", to_i, to_all), -1.0, 1.0)
    theta = np.degrees(np.arccos(cosine))
    sigma = np.where(theta <= SCORE_ANGLE, SCORE_SIGMA_BELOW, SCORE_SIGMA_ABOVE)
    weight = np.exp(-((theta - SCORE_ANGLE) ** 2) / (2 * sigma**2))
    return (weight * visible).sum(axis=0)


def pairs_from_scores(view_ids: list[int], scores: np.ndarray, num_sources: int) -> Pairs:
    """For each view, its best ``num_sources`` views with a positive score, best first."""
    pairs: Pairs = {}
    for i, ref in enumerate(view_ids):
        order = np.argsort(-scores[i], kind="stable")
        pairs[ref] = [(view_ids[j], float(scores[i, j])) for j in order[:num_sources] if scores[i, j] > 0 and j != i]
    return pairs


def visibility(cameras: list[Camera], points: np.ndarray) -> np.ndarray:
    """``(P, N)``: whether each point projects inside each camera's image, in front of it."""
    seen = np.zeros((len(points), len(cameras)), dtype=bool)
    for n, camera in enumerate(cameras):
        uv, z = camera.project(points)
        inside = (uv[:, 0] >= -0.5) & (uv[:, 0] <= camera.width - 0.5)
        inside &= (uv[:, 1] >= -0.5) & (uv[:, 1] <= camera.height - 0.5)
        seen[:, n] = inside & (z > 0)
    return seen


def principal_ray_points(cameras: list[Camera], ranges: list[DepthRange], samples: int = 32) -> np.ndarray:
    """Points along each camera's principal ray (through ``(cx, cy)``) over its depth range."""
    points = []
    for camera, depth in zip(cameras, ranges):
        far = depth.far
        if not math.isfinite(far):
            far = depth.depth_min + (DEFAULT_NUM_DEPTH - 1) * depth.depth_interval
        depths = np.linspace(depth.depth_min, far, samples)
        centre = np.array([[camera.K[0, 2], camera.K[1, 2]]])
        points.append(camera.unproject(np.repeat(centre, samples, axis=0), depths))
    return np.concatenate(points)


def box_points(lower: np.ndarray, upper: np.ndarray, per_axis: int = 12) -> np.ndarray:
    """A regular grid of points filling an axis-aligned box (cell centres)."""
    axes = [lo + (np.arange(per_axis) + 0.5) * (hi - lo) / per_axis for lo, hi in zip(lower, upper)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


def sphere_points(center: np.ndarray, radius: float, per_axis: int = 16) -> np.ndarray:
    """The grid points of the bounding box of a sphere that lie inside the sphere."""
    grid = box_points(center - radius, center + radius, per_axis)
    return grid[np.linalg.norm(grid - center, axis=1) <= radius]


def geometric_pairs(
    view_ids: list[int],
    cameras: list[Camera],
    ranges: list[DepthRange],
    num_sources: int,
    volume_points: np.ndarray | None = None,
) -> Pairs:
    """View selection from camera geometry alone (volume samples, else principal rays)."""
    use_volume = volume_points is not None and len(volume_points) > 0
    points = volume_points if use_volume else principal_ray_points(cameras, ranges)
    centers = np.stack([camera.center for camera in cameras])
    return pairs_from_scores(view_ids, triangulation_scores(centers, points, visibility(cameras, points)), num_sources)


def given_pairs(path: Path, view_ids: list[int]) -> Pairs:
    """A user's pair file, checked against the imported views."""
    pair_file = read_pair_file(path)
    known = set(view_ids)
    for ref, sources in pair_file.pairs.items():
        named = [(ref, pair_file.ref_lines[ref])] + [(src, pair_file.source_lines[ref]) for src, _ in sources]
        for view_id, line in named:
            if view_id not in known:
                raise AarmvsError(
                    f"{path}: line {line} names view {view_id}, which the imported scene does not have "
                    f"({len(view_ids)} views, ids {min(view_ids)} to {max(view_ids)})"
                )
    return pair_file.pairs


def volume_depth_ranges(
    source: Path, cameras: list[Camera], extent: Callable[[int, Camera], tuple[float, float]], options: ImportOptions
) -> list[DepthRange]:
    """Per camera, the bounding volume's depth extent ``extent(index, camera) -> (near, far)``, widened."""
    margin = VOLUME_MARGIN if options.depth_margin is None else options.depth_margin
    ranges = []
    for index, camera in enumerate(cameras):
        near, far = extent(index, camera)
        if far <= 0:
            raise AarmvsError(f"{source}: view {index} looks away from the bounding volume")
        ranges.append(widened_range(max(near, 0.0), far, margin, options))
    return ranges


def assemble_scene(
    src: Path,
    image_paths: list[Path],
    cameras: list[Camera],
    ranges: list[DepthRange],
    options: ImportOptions,
    volume: np.ndarray | None = None,
    scores: np.ndarray | None = None,
) -> Scene:
    """Views numbered 0..n-1 with their depth ranges, and pairs from ``--pairs``, else from ``scores``
    (view-pair scores from sparse points), else from the geometry (``volume``: points of the scene's
    bounding volume, if known)."""
    view_ids = list(range(len(cameras)))
    views = {i: View(i, image_paths[i], cameras[i], r.depth_min, r.depth_interval, r.num_depth, r.depth_max)
             for i, r in zip(view_ids, ranges)}  # fmt: skip
    if options.pairs is not None:
        pairs = given_pairs(Path(options.pairs), view_ids)
    elif scores is not None:
        pairs = pairs_from_scores(view_ids, scores, options.num_sources)
    else:
        pairs = geometric_pairs(view_ids, cameras, ranges, options.num_sources, volume)
    return Scene(src, views, pairs)
