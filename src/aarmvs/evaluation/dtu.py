"""The DTU point-cloud protocol: the official MATLAB evaluation (``BaseEvalMain_web.m``,
``PointCompareMain.m``, ``MaxDistCP.m``, ``reducePts_haa.m``, ``ComputeStat_web.m``) in numpy/scipy.

Steps, as in the MATLAB code:

1. thin the prediction so that no two points are within 0.2 mm (random order, seeded here);
2. accuracy: distance of every thinned predicted point to the nearest ground-truth (STL) point, kept
   for points inside the observation mask (``ObsMask``, ``BB``, ``Res`` of ``ObsMask<scan>_10.mat``);
3. completeness: distance of every ground-truth point to the nearest thinned predicted point (all of
   them, not only those in the mask), kept for ground-truth points above the plane ``P`` of
   ``Plane<scan>.mat`` (``[x y z 1] . P > 0``);
4. both: only points in MATLAB's search blocks (60 mm cubes from ``BB``'s lower corner) get a
   distance; distances of 20 mm or more are discarded; accuracy and completeness are the means.

docs/evaluation.md lists every place where this and the MATLAB code can differ.
"""

from __future__ import annotations

import math
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aarmvs.errors import file_error
from aarmvs.evaluation.options import DtuOptions
from aarmvs.evaluation.pointcloud import (
    AccuracyCompleteness,
    DistanceSummary,
    as_points,
    nearest_distances,
    thin_points,
)


@dataclass(frozen=True)
class ObservationMask:
    """DTU's voxel mask of the observed volume: ``mask[i, j, k]`` covers the voxel centred at
    ``bbox[0] + resolution * (i, j, k)``; ``bbox`` is (2, 3) = lower and upper corner (mm)."""

    mask: np.ndarray
    bbox: np.ndarray
    resolution: float

    def contains(self, points: np.ndarray) -> np.ndarray:
        """Boolean mask of the points that fall in an observed voxel (MATLAB's rounding)."""
        points = as_points(points)
        one_based = matlab_round((points - self.bbox[0]) / self.resolution + 1.0)
        shape = np.asarray(self.mask.shape)
        inside = np.all((one_based >= 1) & (one_based <= shape), axis=1)
        index = one_based[inside].astype(np.int64) - 1
        result = np.zeros(len(points), dtype=bool)
        result[inside] = self.mask[index[:, 0], index[:, 1], index[:, 2]]
        return result


def matlab_round(values: np.ndarray) -> np.ndarray:
    """MATLAB's ``round``: halves away from zero (numpy rounds halves to even)."""
    return np.sign(values) * np.floor(np.abs(values) + 0.5)


#: The most bytes the variables of a .mat file may decode to (DTU's largest ObsMask is about 40 MB).
MAX_MAT_BYTES = 2**31


def _load_mat(path: str | Path) -> dict:
    """Reads a MATLAB .mat file with scipy; errors name the file. The variables' declared shapes are read
    first (headers only), so that a file claiming more than :data:`MAX_MAT_BYTES` is refused unread."""
    from scipy.io import loadmat, whosmat
    from scipy.io.matlab import MatReadError

    path = Path(path)
    if not path.is_file():
        raise file_error(path, "file not found")
    try:
        declared = sum(8 * math.prod(shape) for _, shape, _ in whosmat(str(path)))
        if declared > MAX_MAT_BYTES:
            raise file_error(path, f"its variables declare {declared:,} bytes, more than the {MAX_MAT_BYTES:,} "
                             "accepted (a crafted or foreign file)")
        return loadmat(str(path))
    except NotImplementedError:
        raise file_error(path, "MATLAB v7.3 (HDF5) .mat files are not supported; re-save with -v7") from None
    except (ValueError, OSError, TypeError, IndexError, MatReadError, EOFError, struct.error, zlib.error) as error:
        raise file_error(path, f"not a readable MATLAB .mat file ({error})") from None


def load_observation_mask(path: str | Path) -> ObservationMask:
    """Loads ``ObsMask<scan>_<margin>.mat`` (variables ``ObsMask``, ``BB``, ``Res``)."""
    content = _load_mat(path)
    missing = [name for name in ("ObsMask", "BB", "Res") if name not in content]
    if missing:
        raise file_error(path, f"missing variable(s) {', '.join(missing)} (expected ObsMask, BB, Res)")
    mask = np.asarray(content["ObsMask"]).astype(bool)
    bbox = np.asarray(content["BB"], dtype=np.float64)
    resolution = np.asarray(content["Res"], dtype=np.float64).reshape(-1)
    if mask.ndim != 3:
        raise file_error(path, f"ObsMask must be a 3-D array, got shape {mask.shape}")
    if bbox.shape != (2, 3):
        raise file_error(path, f"BB must be 2x3 (lower and upper corner), got shape {bbox.shape}")
    if resolution.size != 1 or not resolution[0] > 0:
        raise file_error(path, f"Res must be one positive number, got {resolution.tolist()}")
    return ObservationMask(mask, bbox, float(resolution[0]))


def load_plane(path: str | Path) -> np.ndarray:
    """Loads ``Plane<scan>.mat`` (variable ``P``: 4 numbers; kept side ``[x y z 1] . P > 0``)."""
    content = _load_mat(path)
    if "P" not in content:
        raise file_error(path, "missing variable P (the ground plane, 4 numbers)")
    plane = np.asarray(content["P"], dtype=np.float64).reshape(-1)
    if plane.size != 4:
        raise file_error(path, f"P must have 4 numbers, got {plane.size}")
    return plane


def above_plane(points: np.ndarray, plane: np.ndarray) -> np.ndarray:
    """Boolean mask of the points with ``[x y z 1] . P > 0`` (the side the DTU code keeps)."""
    points = as_points(points)
    plane = np.asarray(plane, dtype=np.float64).reshape(4)
    return points @ plane[:3] + plane[3] > 0


def in_search_blocks(points: np.ndarray, bbox: np.ndarray, block_size: float) -> np.ndarray:
    """Points that MATLAB's ``MaxDistCP`` gives a distance to (the others get ``MaxDist`` = discarded).

    Its blocks are half-open cubes ``[BB1 + k*s, BB1 + (k+1)*s)`` for ``k = 0 .. floor((BB2-BB1)/s)``
    per axis, so they cover ``[BB1, BB1 + (floor((BB2-BB1)/s)+1)*s)``: a little past ``BB2``.
    """
    points = as_points(points)
    low = bbox[0]
    blocks = np.floor((bbox[1] - bbox[0]) / block_size) + 1
    high = low + blocks * block_size
    return np.all((points >= low) & (points < high), axis=1)


@dataclass(frozen=True)
class DtuResult(AccuracyCompleteness):
    """Outcome of the DTU protocol.

    ``pred_points`` is the thinned prediction; ``pred_distances`` its accuracy distances (``inf`` =
    outside the mask/blocks or >= max distance); ``gt_distances`` the completeness distances of the
    ground-truth points (``inf`` = below the plane, outside the blocks or >= max distance).
    """

    pred_points: np.ndarray
    pred_in_mask: int
    gt_above_plane: int
    pred_points_input: int
    options: DtuOptions

    def to_dict(self) -> dict:
        return {
            **super().to_dict(),
            "pred_points_input": self.pred_points_input,
            "pred_points_thinned": len(self.pred_points),
            "pred_points_in_mask": self.pred_in_mask,
            "gt_points_above_plane": self.gt_above_plane,
        }


def evaluate_dtu(
    pred_points: np.ndarray,
    gt_points: np.ndarray,
    observation_mask: ObservationMask,
    plane: np.ndarray,
    options: DtuOptions | None = None,
) -> DtuResult:
    """Accuracy and completeness of a predicted cloud by the DTU protocol (see the module docstring)."""
    options = (options or DtuOptions()).validate()
    pred_input = as_points(pred_points, "prediction")
    gt_points = as_points(gt_points, "ground truth")
    pred = pred_input[thin_points(pred_input, options.thin_distance, options.seed)]

    bbox = observation_mask.bbox
    pred_used = observation_mask.contains(pred) & in_search_blocks(pred, bbox, options.block_size)
    pred_distances = np.full(len(pred), np.inf)
    pred_distances[pred_used] = nearest_distances(pred[pred_used], gt_points, options.max_distance)

    gt_above = above_plane(gt_points, plane)
    gt_used = gt_above & in_search_blocks(gt_points, bbox, options.block_size)
    gt_distances = np.full(len(gt_points), np.inf)
    gt_distances[gt_used] = nearest_distances(gt_points[gt_used], pred, options.max_distance)

    return DtuResult(
        accuracy=DistanceSummary.of(pred_distances),
        completeness=DistanceSummary.of(gt_distances),
        pred_points=pred,
        pred_distances=pred_distances,
        gt_distances=gt_distances,
        pred_in_mask=int(np.count_nonzero(observation_mask.contains(pred))),
        gt_above_plane=int(np.count_nonzero(gt_above)),
        pred_points_input=len(pred_input),
        options=options,
    )
