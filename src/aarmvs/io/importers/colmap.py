"""COLMAP sparse models (text and binary), read and written through pycolmap, and their import.

Formats as documented by COLMAP ("Output Format"): ``cameras``, ``images`` and ``points3D`` as
``.txt`` or little-endian ``.bin`` (pycolmap also writes ``rigs`` and ``frames``). Poses are
world-to-camera: quaternion ``qw qx qy qz`` and ``t``. The model is held in this module's plain
dataclasses, so the importer needs no pycolmap types.

Only the pinhole part of a camera model is used. For models with distortion the images must
already be undistorted (``colmap image_undistorter``); a warning says so when any coefficient is
non-zero. Depth ranges and view selection come from the sparse points (see :mod:`.common`).
"""

from __future__ import annotations

import logging
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from aarmvs.errors import AarmvsError, file_error
from aarmvs.geometry.camera import Camera
from aarmvs.io.images import image_size
from aarmvs.io.importers.common import (
    SPARSE_MARGIN,
    DepthRange,
    assemble_scene,
    no_depth_range_error,
    triangulation_scores,
    user_depth_range,
    widened_range,
)
from aarmvs.io.importers.options import ImportOptions
from aarmvs.io.scene import Scene

log = logging.getLogger(__name__)

# name: (model id, number of parameters, how K is stored: "f" = f cx cy, "fxfy" = fx fy cx cy)
CAMERA_MODELS: dict[str, tuple[int, int, str]] = {
    "SIMPLE_PINHOLE": (0, 3, "f"),
    "PINHOLE": (1, 4, "fxfy"),
    "SIMPLE_RADIAL": (2, 4, "f"),
    "RADIAL": (3, 5, "f"),
    "OPENCV": (4, 8, "fxfy"),
    "OPENCV_FISHEYE": (5, 8, "fxfy"),
    "FULL_OPENCV": (6, 12, "fxfy"),
    "FOV": (7, 5, "fxfy"),
    "SIMPLE_RADIAL_FISHEYE": (8, 4, "f"),
    "RADIAL_FISHEYE": (9, 5, "f"),
    "THIN_PRISM_FISHEYE": (10, 12, "fxfy"),
    "RAD_TAN_THIN_PRISM_FISHEYE": (11, 16, "fxfy"),
}
MIN_POINTS_FOR_RANGE = 5


@dataclass
class ColmapCamera:
    id: int
    model: str
    width: int
    height: int
    params: np.ndarray

    def intrinsic(self) -> np.ndarray:
        """The pinhole ``K`` (distortion ignored)."""
        kind = CAMERA_MODELS[self.model][2]
        p = self.params
        fx, fy, cx, cy = (p[0], p[0], p[1], p[2]) if kind == "f" else (p[0], p[1], p[2], p[3])
        return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])

    def is_distorted(self) -> bool:
        """Whether any parameter beyond the pinhole ones is non-zero."""
        pinhole = 3 if CAMERA_MODELS[self.model][2] == "f" else 4
        return self.model not in ("SIMPLE_PINHOLE", "PINHOLE") and bool(np.any(self.params[pinhole:] != 0))


@dataclass
class ColmapImage:
    id: int
    qvec: np.ndarray  # qw qx qy qz, world to camera
    tvec: np.ndarray
    camera_id: int
    name: str
    xys: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    point3d_ids: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def rotation(self) -> np.ndarray:
        return quaternion_to_rotation(self.qvec)


@dataclass
class ColmapPoint:
    id: int
    xyz: np.ndarray
    rgb: np.ndarray
    error: float
    image_ids: np.ndarray
    point2d_idxs: np.ndarray


@dataclass
class ColmapModel:
    cameras: dict[int, ColmapCamera]
    images: dict[int, ColmapImage]
    points: dict[int, ColmapPoint]


def quaternion_to_rotation(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of the quaternion ``(w, x, y, z)`` (normalised first)."""
    w, x, y, z = np.asarray(q, dtype=np.float64) / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


def rotation_to_quaternion(R: np.ndarray) -> np.ndarray:
    """Quaternion ``(w, x, y, z)`` with ``w >= 0`` of a rotation matrix."""
    R = np.asarray(R, dtype=np.float64)
    # Largest-component method, numerically stable for every rotation.
    trace = np.trace(R)
    candidates = np.array([trace, R[0, 0], R[1, 1], R[2, 2]])
    k = int(np.argmax(candidates))
    if k == 0:
        s = 2.0 * np.sqrt(1.0 + trace)
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif k == 1:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif k == 2:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    q = np.array(q)
    return q if q[0] >= 0 else -q


# Finding and reading ---------------------------------------------------------------------------------------
def find_model_folder(src: Path) -> Path | None:
    """The folder holding ``cameras.txt|bin``: ``src``, ``src/sparse/0``, ``src/sparse`` or ``src/0``."""
    for folder in (src, src / "sparse" / "0", src / "sparse", src / "0"):
        if any((folder / f"cameras{ext}").is_file() for ext in (".bin", ".txt")):
            return folder
    return None


def _pycolmap(path: Path):
    try:
        import pycolmap
    except ImportError:
        raise file_error(path, "reading and writing COLMAP models needs pycolmap: pip install 'aarmvs[colmap]'") from None
    return pycolmap


def read_model(folder: str | Path) -> ColmapModel:
    """Reads a COLMAP sparse model with pycolmap: binary if ``cameras.bin`` exists, else text."""
    folder = Path(folder)
    binary = (folder / "cameras.bin").is_file()
    ext = ".bin" if binary else ".txt"
    for path in (folder / f"{name}{ext}" for name in ("cameras", "images", "points3D")):
        if not path.is_file():
            raise file_error(path, "missing part of the COLMAP model")
    pycolmap = _pycolmap(folder)
    reconstruction = pycolmap.Reconstruction()
    try:
        (reconstruction.read_binary if binary else reconstruction.read_text)(str(folder))
    except (RuntimeError, ValueError, IndexError, OverflowError) as error:
        reason = str(error).strip().splitlines()[-1] if str(error).strip() else type(error).__name__
        raise file_error(folder, f"malformed COLMAP {'binary' if binary else 'text'} model ({reason})") from None
    model = _from_reconstruction(reconstruction, folder)
    _check_finite(model.cameras, model.images, [folder / f"cameras{ext}", folder / f"images{ext}"])
    return model


def _check_finite(cameras: dict, images: dict, paths: list[Path]) -> None:
    """Every camera's parameters and every image's pose are finite (checked before anything is written)."""
    for camera in cameras.values():
        if not np.all(np.isfinite(camera.params)):
            raise file_error(paths[0], f"camera {camera.id} has a non-finite parameter ({camera.params.tolist()})")
    for image in images.values():
        if not (np.all(np.isfinite(image.qvec)) and np.all(np.isfinite(image.tvec))):
            raise file_error(paths[1], f"image {image.id} ({image.name}) has a non-finite pose")


def _from_reconstruction(reconstruction, folder: Path) -> ColmapModel:
    """pycolmap's reconstruction as this module's plain dataclasses."""
    cameras = {}
    for camera_id, camera in reconstruction.cameras.items():
        name = camera.model.name
        if name not in CAMERA_MODELS:
            raise file_error(folder, f"camera {camera_id} has a camera model this importer does not know ({name})")
        cameras[camera_id] = ColmapCamera(camera_id, name, camera.width, camera.height,
                                          np.array(camera.params, dtype=np.float64))
    images = {}
    for image_id, image in reconstruction.images.items():
        if not image.has_pose:
            continue  # not registered: no pose to import
        pose = image.cam_from_world()
        x, y, z, w = pose.rotation.quat
        points2d = image.points2D
        xys = np.array([point.xy for point in points2d], dtype=np.float64).reshape(-1, 2)
        ids = np.array([point.point3D_id if point.has_point3D() else -1 for point in points2d], dtype=np.int64)
        images[image_id] = ColmapImage(image_id, np.array([w, x, y, z]), np.array(pose.translation, dtype=np.float64),
                                       image.camera_id, image.name, xys, ids)
    points = {}
    for point_id, point in reconstruction.points3D.items():
        elements = point.track.elements
        points[point_id] = ColmapPoint(
            point_id, np.array(point.xyz, dtype=np.float64), np.array(point.color, dtype=np.uint8), float(point.error),
            np.array([e.image_id for e in elements], dtype=np.int64),
            np.array([e.point2D_idx for e in elements], dtype=np.int64),
        )  # fmt: skip
    return ColmapModel(cameras, images, points)


def _to_reconstruction(model: ColmapModel, folder: Path):
    """The dataclasses as a pycolmap reconstruction (one trivial rig per camera, one frame per image)."""
    pycolmap = _pycolmap(folder)
    reconstruction = pycolmap.Reconstruction()
    for c in model.cameras.values():
        reconstruction.add_camera_with_trivial_rig(pycolmap.Camera(
            camera_id=c.id, model=c.model, width=c.width, height=c.height, params=np.asarray(c.params, np.float64)))
    for im in model.images.values():
        image = pycolmap.Image(name=im.name, keypoints=np.asarray(im.xys, np.float64).reshape(-1, 2),
                               camera_id=im.camera_id, image_id=im.id)
        w, x, y, z = np.asarray(im.qvec, np.float64)
        pose = pycolmap.Rigid3d(pycolmap.Rotation3d(np.array([x, y, z, w])), np.asarray(im.tvec, np.float64))
        reconstruction.add_image_with_trivial_frame(image, pose)
    for p in model.points.values():
        track = pycolmap.Track()
        for image_id, index in zip(p.image_ids.tolist(), p.point2d_idxs.tolist()):
            track.add_element(image_id, index)
        point = pycolmap.Point3D(xyz=np.asarray(p.xyz, np.float64), color=np.asarray(p.rgb, np.uint8),
                                 error=float(p.error), track=track)
        reconstruction.add_point3D_with_id(p.id, point)
        for image_id, index in zip(p.image_ids.tolist(), p.point2d_idxs.tolist()):
            reconstruction.images[image_id].set_point3D_for_point2D(index, p.id)
    return reconstruction


# Writing ---------------------------------------------------------------------------------------------------
def write_model(folder: str | Path, model: ColmapModel, binary: bool = True) -> Path:
    """Writes a COLMAP sparse model (``.bin`` or ``.txt``) into ``folder`` with pycolmap; returns ``folder``.

    Each file is written beside its final name and renamed into place.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    reconstruction = _to_reconstruction(model, folder)
    with tempfile.TemporaryDirectory(prefix=".colmap-model-", dir=folder) as staging:
        (reconstruction.write_binary if binary else reconstruction.write_text)(staging)
        for written in sorted(Path(staging).iterdir()):
            os.replace(written, folder / written.name)  # a rename: the final name never holds half a file
    return folder


# Import ----------------------------------------------------------------------------------------------------
def load_colmap(src: str | Path, options: ImportOptions | None = None) -> Scene:
    """Reads a COLMAP workspace or model folder into a :class:`Scene` (views in image-name order).

    ``options`` are validated by the caller (:func:`.convert.load_source`, :func:`.convert.import_scene`).
    """
    src, options = Path(src), options or ImportOptions()
    folder = find_model_folder(src)
    if folder is None:
        raise file_error(src, "no COLMAP model (cameras.txt or cameras.bin in it or in sparse/ or sparse/0/)")
    model = read_model(folder)
    if not model.images:
        raise file_error(folder, "the COLMAP model has no registered images")
    image_dir = _image_folder(src, folder, options)
    ordered = sorted(model.images.values(), key=lambda im: im.name)
    cameras = [_camera(model, im, image_dir, folder) for im in ordered]
    point_ids = np.array(sorted(model.points), dtype=np.int64)
    xyz = np.array([model.points[i].xyz for i in point_ids]).reshape(-1, 3)
    seen = _track_visibility(model, ordered, point_ids)
    ranges = _depth_ranges(src, cameras, ordered, xyz, seen, options)
    centers = np.stack([camera.center for camera in cameras])
    scores = None if options.pairs is not None else triangulation_scores(centers, xyz, seen)
    paths = [image_dir / image.name for image in ordered]
    return assemble_scene(src, paths, cameras, ranges, options, scores=scores)


def _image_folder(src: Path, model_folder: Path, options: ImportOptions) -> Path:
    if options.images is not None:
        candidates = [Path(options.images)]
    else:
        candidates = [src / "images", model_folder.parent / "images", model_folder.parent.parent / "images"]
    found = next((c for c in candidates if c.is_dir()), None)
    if found is None:
        raise file_error(src, "no images/ folder beside the COLMAP model; pass --images")
    return found


def _camera(model: ColmapModel, image: ColmapImage, image_dir: Path, folder: Path) -> Camera:
    if image.camera_id not in model.cameras:
        raise file_error(folder, f"image {image.name} uses camera {image.camera_id}, which is not in the model")
    colmap_camera = model.cameras[image.camera_id]
    if colmap_camera.is_distorted():
        log.warning(
            "%s: camera %d is %s with distortion; only its pinhole part is used, so the images must be "
            "undistorted (colmap image_undistorter)", folder, colmap_camera.id, colmap_camera.model,
        )  # fmt: skip
    path = image_dir / image.name
    if not path.is_file():
        raise file_error(image_dir, f"COLMAP image {image.name} is not in this folder")
    width, height = image_size(path)
    if (width, height) != (colmap_camera.width, colmap_camera.height):
        expected = f"{colmap_camera.width}x{colmap_camera.height}"
        raise file_error(path, f"image is {width}x{height}, its COLMAP camera is {expected}")
    return Camera(colmap_camera.intrinsic(), image.rotation(), image.tvec, width, height)


def _track_visibility(model: ColmapModel, ordered: list[ColmapImage], point_ids: np.ndarray) -> np.ndarray:
    """``(P, N)`` bool: which images observe which points (from the images' 2D points)."""
    seen = np.zeros((len(point_ids), len(ordered)), dtype=bool)
    for n, image in enumerate(ordered):
        observed = image.point3d_ids[image.point3d_ids >= 0]
        rows = np.searchsorted(point_ids, observed)
        valid = (rows < len(point_ids)) & (point_ids[np.minimum(rows, len(point_ids) - 1)] == observed)
        seen[rows[valid], n] = True
    return seen


def _depth_ranges(
    src: Path, cameras: list[Camera], ordered: list[ColmapImage], xyz: np.ndarray, seen: np.ndarray,
    options: ImportOptions,
) -> list[DepthRange]:  # fmt: skip
    if options.has_depth_range:
        return [user_depth_range(options)] * len(cameras)
    margin = SPARSE_MARGIN if options.depth_margin is None else options.depth_margin
    ranges = []
    for n, camera in enumerate(cameras):
        depths = camera.world_to_camera(xyz[seen[:, n]])[:, 2] if len(xyz) else np.zeros(0)
        depths = depths[depths > 0]
        if len(depths) < MIN_POINTS_FOR_RANGE:
            raise no_depth_range_error(src, f"image {ordered[n].name} sees {len(depths)} sparse points")
        near, far = np.percentile(depths, [1.0, 99.0])
        if not far > near:
            raise AarmvsError(f"{src}: the sparse points of image {ordered[n].name} all lie at one depth")
        ranges.append(widened_range(float(near), float(far), margin, options))
    return ranges
