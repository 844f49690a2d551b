"""The region of interest: an oriented box around the object; fusion keeps only the points inside it.

Without masks, a cloud of photos also holds the table, the background and floaters in front of the
object. Like OpenMVS and Meshroom, the box comes from the sparse points of structure from motion:

* ``auto`` (the default): the scene's own ``roi.json`` if it has one, else the sparse points of
  ``SCENE/sparse/`` (what ``aarmvs sfm`` writes) seen by at least :data:`MIN_TRACK` photos: the box
  along their principal axes (of the :data:`CORE_PERCENTILE` % nearest their median) from the :data:`PERCENTILE` th to the (100 - :data:`PERCENTILE`) th
  percentile of each axis, widened by :data:`MARGIN` of its size on every side. A scene with neither
  (a calibrated scene without sparse points) has no region;
* ``none``: every point is kept;
* a file: a box as a run writes it (``OUT/roi.json``: ``center``, ``axes`` (three unit rows),
  ``half_size``, all in scene units), or a PLY of points whose box is found as above (every point counts).

The run writes the box it used to ``OUT/roi.json``, so that a user can edit it and pass it back.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aarmvs.errors import AarmvsError, file_error
from aarmvs.io.layout import ROI_FILE

#: Sparse points seen by fewer photos than this are left out of the box (two-view points hold most outliers).
MIN_TRACK = 3
#: The box spans this percentile to 100 minus it of the points along each principal axis.
PERCENTILE = 1.0
#: Widening of the box on every side, as a share of its size along that axis.
MARGIN = 0.1
#: The box's axes are the principal axes of the points up to this percentile of the distance to their median.
CORE_PERCENTILE = 90.0
#: Fewest points a box is made from.
MIN_POINTS = 20


@dataclass(frozen=True)
class RegionOfInterest:
    """An oriented box: ``center + axes.T @ (s * half_size)`` for ``s`` in ``[-1, 1]^3``."""

    center: np.ndarray
    """(3,) world point."""
    axes: np.ndarray
    """(3, 3) rows: the box's unit axes in world coordinates (orthonormal)."""
    half_size: np.ndarray
    """(3,) half the box's extent along each axis (scene units)."""
    source: str = ""
    """Where it came from (for the log and ``roi.json``)."""

    def contains(self, points: np.ndarray) -> np.ndarray:
        """``(N,)`` bool: which of the ``(N, 3)`` world points lie inside."""
        local = (np.asarray(points, np.float64) - self.center) @ self.axes.T
        return np.all(np.abs(local) <= self.half_size, axis=1)

    def contains_tensor(self, points):
        """:meth:`contains` for a ``(N, 3)`` torch tensor, on its device (a bool tensor)."""
        import torch

        def tensor(values):
            return torch.as_tensor(values, dtype=points.dtype, device=points.device)

        local = (points - tensor(self.center)) @ tensor(self.axes).T
        return (local.abs() <= tensor(self.half_size)).all(dim=1)

    def corners(self) -> np.ndarray:
        """(8, 3) world corners."""
        signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)
        return self.center + (signs * self.half_size) @ self.axes

    def to_dict(self) -> dict:
        """JSON-ready (what :func:`read_roi` reads back)."""
        return {"center": self.center.tolist(), "axes": self.axes.tolist(), "half_size": self.half_size.tolist(),
                "source": self.source}

    def describe(self) -> str:
        """One line: the box's size and where it came from."""
        size = " x ".join(f"{2 * h:.4g}" for h in self.half_size)
        return f"region of interest: box {size} (scene units) from {self.source}"


def box_of_points(points: np.ndarray, source: str, percentile: float = PERCENTILE,
                  margin: float = MARGIN) -> RegionOfInterest:
    """The robust oriented box of ``(N, 3)`` points (principal axes, percentiles, margin; see the module)."""
    points = np.asarray(points, np.float64).reshape(-1, 3)
    points = points[np.all(np.isfinite(points), axis=1)]
    if len(points) < MIN_POINTS:
        raise AarmvsError(f"{source}: {len(points)} points, too few for a region of interest (at least {MIN_POINTS})")
    # The axes come from the points nearest the median (far outliers would turn them), the extent from all.
    distances = np.linalg.norm(points - np.median(points, axis=0), axis=1)
    core = points[distances <= np.percentile(distances, CORE_PERCENTILE)]
    mean = core.mean(axis=0)
    _, _, axes = np.linalg.svd(core - mean, full_matrices=False)
    if np.linalg.det(axes) < 0:
        axes[2] = -axes[2]  # right-handed
    local = (points - mean) @ axes.T
    low, high = np.percentile(local, [percentile, 100.0 - percentile], axis=0)
    extent = np.maximum(high - low, 1e-9 * max(float(np.abs(local).max()), 1.0))
    low, high = low - margin * extent, high + margin * extent
    center = mean + ((low + high) / 2.0) @ axes
    return RegionOfInterest(center, axes, (high - low) / 2.0, source)


def sparse_points(scene_root: Path, min_track: int = MIN_TRACK) -> np.ndarray | None:
    """The points of ``scene_root/sparse/`` seen by at least ``min_track`` images, or None without a model."""
    from aarmvs.io.importers.colmap import find_model_folder, read_model

    sparse = Path(scene_root) / "sparse"
    folder = find_model_folder(sparse) if sparse.is_dir() else None
    if folder is None:
        return None
    model = read_model(folder)
    kept = [point.xyz for point in model.points.values() if len(set(point.image_ids.tolist())) >= min_track]
    return np.array(kept, dtype=np.float64).reshape(-1, 3)


def auto_roi(scene_root: str | Path) -> RegionOfInterest | None:
    """The scene's ``roi.json``, else the box of its sparse points, else None (see the module)."""
    scene_root = Path(scene_root)
    if (scene_root / ROI_FILE).is_file():
        return read_roi(scene_root / ROI_FILE)
    points = sparse_points(scene_root)
    if points is None:
        return None
    return box_of_points(points, f"{len(points)} sparse points seen by >= {MIN_TRACK} photos")


def read_roi(path: str | Path) -> RegionOfInterest:
    """A box from ``roi.json`` or from the points of a PLY; raises a one-line error naming the file."""
    path = Path(path)
    if not path.is_file():
        raise file_error(path, "region-of-interest file does not exist (give a roi.json, a PLY of points, auto or none)")
    if path.suffix.lower() == ".ply":
        from aarmvs.io.ply import read_ply

        return box_of_points(read_ply(path).points, str(path))
    try:
        values = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as error:
        raise file_error(path, f"not a readable JSON region of interest ({type(error).__name__})") from None
    return _box_from_dict(values, path)


def _box_from_dict(values, path: Path) -> RegionOfInterest:
    """Checks the fields of a ``roi.json``."""
    if not isinstance(values, dict):
        raise file_error(path, "a region of interest is a JSON object with center, axes and half_size")
    shapes = {"center": (3,), "axes": (3, 3), "half_size": (3,)}
    arrays = {}
    for name, shape in shapes.items():
        try:
            array = np.array(values[name], dtype=np.float64)
        except (KeyError, TypeError, ValueError):
            raise file_error(path, f"{name} is missing or not numbers") from None
        if array.shape != shape or not np.all(np.isfinite(array)):
            raise file_error(path, f"{name} must be {' x '.join(map(str, shape))} finite numbers")
        arrays[name] = array
    if not np.all(arrays["half_size"] > 0):
        raise file_error(path, "half_size must be positive")
    if not np.allclose(arrays["axes"] @ arrays["axes"].T, np.eye(3), atol=1e-6):
        raise file_error(path, "axes must be three orthonormal rows")
    source = values.get("source")
    return RegionOfInterest(arrays["center"], arrays["axes"], arrays["half_size"],
                            str(path) if not isinstance(source, str) or not source else f"{path} ({source})")


def resolve_roi(choice: str | Path | None, scene_root: str | Path) -> RegionOfInterest | None:
    """The box ``--roi`` asks for on this scene: ``auto``, ``none`` (None) or a file."""
    if choice is None or str(choice) == "none":
        return None
    if str(choice) == "auto":
        return auto_roi(scene_root)
    return read_roi(choice)

