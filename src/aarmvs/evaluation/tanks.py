"""Tanks and Temples: precision, recall and F-score at the scene's threshold tau.

Follows the benchmark's Python toolbox (``evaluation.py``): the prediction is transformed by an
optional 4x4 alignment, both clouds are cropped by an optional selection-polygon volume (the
benchmark's ``<scene>.json``), both are voxel-downsampled at ``tau / 2`` (Open3D's centroid voxel
grid), and distances go both ways. Precision and recall count distances strictly below tau; the
cumulative curves run up to 5 tau in steps of tau / 100. The toolbox's trajectory registration and
ICP refinement are not done here: the alignment given is used as it is (docs/evaluation.md).

Cropping and downsampling run through Open3D where it is installed, as in the toolbox
(``SelectionPolygonVolume.crop_point_cloud``, ``voxel_down_sample``); elsewhere the NumPy
implementations here give the same points (tested equal).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from typing_extensions import TypedDict  # pydantic needs this one before Python 3.12

from aarmvs.errors import AarmvsError, file_error
from aarmvs.evaluation.options import TanksOptions
from aarmvs.io.decode import decode, not_an_object, read_document
from aarmvs.evaluation.pointcloud import (
    PrecisionRecall,
    as_points,
    cumulative_curve,
    fscore_from_distances,
    nearest_distances,
    voxel_downsample,
)

_AXES = {"x": 0, "y": 1, "z": 2}
#: An alignment file holds 16 numbers; anything larger is not one.
MAX_ALIGNMENT_BYTES = 64 * 1024


class CropRecord(TypedDict):
    """The fields of the benchmark's crop file that are read (Open3D ``SelectionPolygonVolume`` JSON)."""

    axis_min: float
    axis_max: float
    orthogonal_axis: str
    bounding_polygon: list[tuple[float, float, float]]


@dataclass(frozen=True)
class CropVolume:
    """A prism: a polygon in the plane of two axes, extruded along ``axis`` from ``axis_min`` to ``axis_max``.

    ``polygon`` is (M, 2): the vertices' coordinates on the two other axes, in increasing axis order.
    """

    axis: int
    axis_min: float
    axis_max: float
    polygon: np.ndarray

    @staticmethod
    def from_json(path: str | Path) -> "CropVolume":
        """Reads the benchmark's crop file (Open3D ``SelectionPolygonVolume`` JSON)."""
        path = Path(path)
        if not path.is_file():
            raise file_error(path, "file not found")
        content = read_document(path, "crop file")
        if not isinstance(content, dict):
            raise not_an_object(path, "the crop file", content)
        content = decode(content, CropRecord, path)
        axis_name = content["orthogonal_axis"].lower()
        if axis_name not in _AXES:
            raise file_error(path, f"orthogonal_axis must be X, Y or Z, got {content['orthogonal_axis']!r}")
        axis = _AXES[axis_name]
        vertices = np.asarray(content["bounding_polygon"], dtype=np.float64).reshape(-1, 3)
        axis_min, axis_max = content["axis_min"], content["axis_max"]
        if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) < 3:
            raise file_error(path, f"bounding_polygon must be 3 or more [x, y, z] points, got shape {vertices.shape}")
        if not axis_min <= axis_max:
            raise file_error(path, f"axis_min ({axis_min}) is above axis_max ({axis_max})")
        others = [a for a in range(3) if a != axis]
        return CropVolume(axis, axis_min, axis_max, vertices[:, others])

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Boolean mask of the points inside the volume (height range inclusive, polygon by crossings)."""
        points = as_points(points)
        height = points[:, self.axis]
        inside = (height >= self.axis_min) & (height <= self.axis_max)
        others = [a for a in range(3) if a != self.axis]
        candidates = np.flatnonzero(inside)
        inside[candidates] = point_in_polygon(points[candidates][:, others], self.polygon)
        return inside


def point_in_polygon(points_2d: np.ndarray, polygon: np.ndarray) -> np.ndarray:
    """Even-odd (crossing number) test of (N, 2) points against an (M, 2) polygon."""
    x, y = points_2d[:, 0], points_2d[:, 1]
    inside = np.zeros(len(points_2d), dtype=bool)
    for (x0, y0), (x1, y1) in zip(polygon, np.roll(polygon, -1, axis=0)):
        if y1 == y0:
            continue  # a horizontal edge never straddles a point's horizontal ray
        straddles = (y0 > y) != (y1 > y)
        crossing_x = x0 + (y - y0) * (x1 - x0) / (y1 - y0)
        inside ^= straddles & (x < crossing_x)
    return inside


def load_alignment(path: str | Path) -> np.ndarray:
    """Reads a 4x4 transform (16 whitespace-separated numbers, row-major) from a text file."""
    path = Path(path)
    if path.is_file() and path.stat().st_size > MAX_ALIGNMENT_BYTES:
        raise file_error(path, f"larger than {MAX_ALIGNMENT_BYTES // 1024} KiB: not a text file of 16 numbers")
    try:
        matrix = np.loadtxt(path, dtype=np.float64)
    except FileNotFoundError:
        raise file_error(path, "file not found") from None
    except (OSError, ValueError) as error:
        raise file_error(path, f"not a text file of 16 numbers ({error})") from None
    if matrix.size != 16:
        raise file_error(path, f"expected a 4x4 matrix (16 numbers), got {matrix.size}")
    matrix = matrix.reshape(4, 4)
    if not np.all(np.isfinite(matrix)):
        raise file_error(path, "the alignment matrix has non-finite entries")
    if not abs(np.linalg.det(matrix[:3, :3])) > 0 or not np.any(matrix[3]):
        raise file_error(path, "the alignment matrix is singular (it maps the cloud onto a plane, line or point)")
    return matrix


def transform_points(points: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """Applies a 4x4 homogeneous transform to (N, 3) points (divides by w when the last row is not 0 0 0 1)."""
    points = as_points(points)
    homogeneous = points @ matrix[:3, :3].T + matrix[:3, 3]
    w = points @ matrix[3, :3] + matrix[3, 3]
    if np.allclose(matrix[3], [0.0, 0.0, 0.0, 1.0]):
        return homogeneous
    return homogeneous / w[:, None]


def open3d_or_none():
    """Open3D when it imports (its Linux wheel also needs libusb-1.0), else None."""
    try:
        import open3d
    except (ImportError, OSError):
        return None
    return open3d


def crop_points(points: np.ndarray, crop: CropVolume, backend: str = "auto") -> np.ndarray:
    """The points inside ``crop``: Open3D's ``SelectionPolygonVolume`` (``auto`` where installed) or NumPy."""
    o3d = open3d_or_none() if backend != "numpy" else None
    if o3d is None:
        if backend == "open3d":
            raise AarmvsError("Tanks backend 'open3d' asked for, but Open3D does not import")
        return points[crop.contains(points)]
    volume = o3d.visualization.SelectionPolygonVolume()
    volume.orthogonal_axis = "XYZ"[crop.axis]
    volume.axis_min, volume.axis_max = crop.axis_min, crop.axis_max
    vertices = np.zeros((len(crop.polygon), 3))
    vertices[:, [a for a in range(3) if a != crop.axis]] = crop.polygon
    volume.bounding_polygon = o3d.utility.Vector3dVector(vertices)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    return np.asarray(volume.crop_point_cloud(cloud).points)


def downsample_points(points: np.ndarray, voxel: float, backend: str = "auto") -> np.ndarray:
    """Centroids of the occupied voxels: Open3D's ``voxel_down_sample`` (``auto`` where installed) or NumPy."""
    o3d = open3d_or_none() if backend != "numpy" else None
    if o3d is None:
        if backend == "open3d":
            raise AarmvsError("Tanks backend 'open3d' asked for, but Open3D does not import")
        return voxel_downsample(points, voxel)[0]
    if len(points) == 0:
        return points.copy()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    return np.asarray(cloud.voxel_down_sample(voxel).points)


@dataclass(frozen=True)
class TanksResult:
    """Outcome of the Tanks and Temples evaluation; arrays refer to the downsampled clouds."""

    scores: PrecisionRecall
    curve_distances: np.ndarray
    precision_curve: np.ndarray
    recall_curve: np.ndarray
    pred_points: np.ndarray
    gt_points: np.ndarray
    pred_distances: np.ndarray
    gt_distances: np.ndarray
    options: TanksOptions

    def to_dict(self) -> dict:
        return {
            **self.scores.to_dict(),
            "pred_points_used": len(self.pred_points),
            "gt_points_used": len(self.gt_points),
        }


def curve_distances(options: TanksOptions) -> np.ndarray:
    """The distances at which the cumulative curves are sampled: tau/steps, 2 tau/steps, ... stretch*tau."""
    steps = int(round(options.curve_stretch * options.curve_steps_per_tau))
    return options.tau / options.curve_steps_per_tau * np.arange(1, steps + 1)


def evaluate_tanks(
    pred_points: np.ndarray,
    gt_points: np.ndarray,
    options: TanksOptions | None = None,
    alignment: np.ndarray | None = None,
    crop: CropVolume | None = None,
) -> TanksResult:
    """Precision/recall/F-score of ``pred_points`` against ``gt_points`` the Tanks and Temples way."""
    options = (options or TanksOptions()).validate()
    pred = as_points(pred_points, "prediction")
    gt = as_points(gt_points, "ground truth")
    if alignment is not None:
        pred = transform_points(pred, np.asarray(alignment, dtype=np.float64).reshape(4, 4))
    if crop is not None:
        pred, gt = crop_points(pred, crop, options.backend), crop_points(gt, crop, options.backend)
    if options.voxel_factor > 0:
        voxel = options.voxel_factor * options.tau
        pred = downsample_points(pred, voxel, options.backend)
        gt = downsample_points(gt, voxel, options.backend)
    # Unbounded searches: every point counts (a far one as a miss), and the figures show all of them.
    pred_distances = nearest_distances(pred, gt)
    gt_distances = nearest_distances(gt, pred)
    distances = curve_distances(options)
    return TanksResult(
        scores=fscore_from_distances(pred_distances, gt_distances, options.tau),
        curve_distances=distances,
        precision_curve=cumulative_curve(pred_distances, distances),
        recall_curve=cumulative_curve(gt_distances, distances),
        pred_points=pred,
        gt_points=gt,
        pred_distances=pred_distances,
        gt_distances=gt_distances,
        options=options,
    )
