"""COLMAP sparse models (text and binary), read and written by this module, and their import.

Formats as documented by COLMAP ("Output Format"): ``cameras``, ``images`` and ``points3D`` as
``.txt`` (``#`` comments; each image takes two lines, the second its 2D points, possibly empty)
or little-endian ``.bin``. Poses are world-to-camera: quaternion ``qw qx qy qz`` and ``t``.

Only the pinhole part of a camera model is used. For models with distortion the images must
already be undistorted (``colmap image_undistorter``); a warning says so when any coefficient is
non-zero. Depth ranges and view selection come from the sparse points (see :mod:`.common`).
"""

from __future__ import annotations

import logging
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from aarmvs.errors import AarmvsError, file_error
from aarmvs.geometry.camera import Camera
from aarmvs.io.atomic import atomic_path, atomic_write_text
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
_MODEL_BY_ID = {model_id: name for name, (model_id, _, _) in CAMERA_MODELS.items()}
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


def read_model(folder: str | Path) -> ColmapModel:
    """Reads a COLMAP sparse model, binary if ``cameras.bin`` exists, else text."""
    folder = Path(folder)
    binary = (folder / "cameras.bin").is_file()
    ext = ".bin" if binary else ".txt"
    paths = [folder / f"{name}{ext}" for name in ("cameras", "images", "points3D")]
    for path in paths:
        if not path.is_file():
            raise file_error(path, "missing part of the COLMAP model")
    readers = (_read_cameras_bin, _read_images_bin, _read_points_bin) if binary else (
        _read_cameras_txt, _read_images_txt, _read_points_txt)  # fmt: skip
    parts = []
    for reader, path in zip(readers, paths):
        try:
            parts.append(reader(path))
        except (ValueError, IndexError, KeyError, struct.error, UnicodeDecodeError) as error:
            raise file_error(path, f"malformed COLMAP {'binary' if binary else 'text'} file ({error})") from None
    _check_finite(parts[0], parts[1], paths)
    return ColmapModel(*parts)


def _check_finite(cameras: dict, images: dict, paths: list[Path]) -> None:
    """Every camera's parameters and every image's pose are finite (checked before anything is written)."""
    for camera in cameras.values():
        if not np.all(np.isfinite(camera.params)):
            raise file_error(paths[0], f"camera {camera.id} has a non-finite parameter ({camera.params.tolist()})")
    for image in images.values():
        if not (np.all(np.isfinite(image.qvec)) and np.all(np.isfinite(image.tvec))):
            raise file_error(paths[1], f"image {image.id} ({image.name}) has a non-finite pose")


def _text_lines(path: Path) -> list[str]:
    """The lines of a COLMAP text file without comment lines (empty lines are kept)."""
    return [line.strip() for line in path.read_text().splitlines() if not line.lstrip().startswith("#")]


def _check_model(name: str, count: int) -> None:
    if name not in CAMERA_MODELS:
        raise ValueError(f"unknown camera model {name!r}")
    if count != CAMERA_MODELS[name][1]:
        raise ValueError(f"camera model {name} takes {CAMERA_MODELS[name][1]} parameters, got {count}")


def _read_cameras_txt(path: Path) -> dict[int, ColmapCamera]:
    cameras = {}
    for line in _text_lines(path):
        if not line:
            continue
        tokens = line.split()
        params = np.array([float(v) for v in tokens[4:]])
        _check_model(tokens[1], len(params))
        cameras[int(tokens[0])] = ColmapCamera(int(tokens[0]), tokens[1], int(tokens[2]), int(tokens[3]), params)
    return cameras


def _read_images_txt(path: Path) -> dict[int, ColmapImage]:
    lines = _text_lines(path)
    images = {}
    k = 0
    while k < len(lines):
        if not lines[k]:
            k += 1
            continue
        tokens = lines[k].split()
        if len(tokens) < 10:
            raise ValueError(f"image line {tokens!r} has fewer than 10 fields")
        values = [float(v) for v in tokens[1:8]]
        points = lines[k + 1].split() if k + 1 < len(lines) else []
        if len(points) % 3:
            raise ValueError(f"points line of image {tokens[0]} has {len(points)} fields, not a multiple of 3")
        table = np.array(points, dtype=np.float64).reshape(-1, 3)
        images[int(tokens[0])] = ColmapImage(
            int(tokens[0]), np.array(values[:4]), np.array(values[4:]), int(tokens[8]), " ".join(tokens[9:]),
            table[:, :2], table[:, 2].astype(np.int64),
        )  # fmt: skip
        k += 2
    return images


def _read_points_txt(path: Path) -> dict[int, ColmapPoint]:
    points = {}
    for line in _text_lines(path):
        if not line:
            continue
        tokens = line.split()
        track = np.array(tokens[8:], dtype=np.int64).reshape(-1, 2)
        point_id = int(tokens[0])
        points[point_id] = ColmapPoint(
            point_id, np.array([float(v) for v in tokens[1:4]]), np.array([int(v) for v in tokens[4:7]], np.uint8),
            float(tokens[7]), track[:, 0], track[:, 1],
        )  # fmt: skip
    return points


class _Reader:
    """Little-endian reads from a byte buffer."""

    def __init__(self, data: bytes) -> None:
        self.data, self.offset = data, 0

    def read(self, fmt: str) -> tuple:
        size = struct.calcsize("<" + fmt)
        values = struct.unpack_from("<" + fmt, self.data, self.offset)
        self.offset += size
        return values

    def array(self, dtype: str, count: int) -> np.ndarray:
        dtype = np.dtype(dtype)
        if self.offset + dtype.itemsize * count > len(self.data):
            raise ValueError("file ends early")
        values = np.frombuffer(self.data, dtype=dtype, count=count, offset=self.offset)
        self.offset += dtype.itemsize * count
        return values

    def string(self) -> str:
        end = self.data.index(b"\x00", self.offset)
        text = self.data[self.offset : end].decode("utf-8")
        self.offset = end + 1
        return text

    def finish(self) -> None:
        if self.offset != len(self.data):
            raise ValueError(f"{len(self.data) - self.offset} unexpected bytes at the end")


def _read_cameras_bin(path: Path) -> dict[int, ColmapCamera]:
    reader = _Reader(path.read_bytes())
    cameras = {}
    for _ in range(reader.read("Q")[0]):
        camera_id, model_id, width, height = reader.read("iiQQ")
        if model_id not in _MODEL_BY_ID:
            raise ValueError(f"unknown camera model id {model_id}")
        name = _MODEL_BY_ID[model_id]
        params = reader.array("<f8", CAMERA_MODELS[name][1]).astype(np.float64)
        cameras[camera_id] = ColmapCamera(camera_id, name, width, height, params)
    reader.finish()
    return cameras


def _read_images_bin(path: Path) -> dict[int, ColmapImage]:
    reader = _Reader(path.read_bytes())
    images = {}
    for _ in range(reader.read("Q")[0]):
        image_id, *pose, camera_id = reader.read("i7di")
        name = reader.string()
        count = reader.read("Q")[0]
        table = reader.array([("x", "<f8"), ("y", "<f8"), ("id", "<i8")], count)
        xys = np.stack([table["x"], table["y"]], axis=1)
        images[image_id] = ColmapImage(
            image_id, np.array(pose[:4]), np.array(pose[4:]), camera_id, name, xys, table["id"].astype(np.int64)
        )
    reader.finish()
    return images


def _read_points_bin(path: Path) -> dict[int, ColmapPoint]:
    reader = _Reader(path.read_bytes())
    points = {}
    for _ in range(reader.read("Q")[0]):
        point_id, x, y, z, r, g, b, error, length = reader.read("Q3d3BdQ")
        track = reader.array([("image", "<i4"), ("index", "<i4")], length)
        points[point_id] = ColmapPoint(
            point_id, np.array([x, y, z]), np.array([r, g, b], np.uint8), error,
            track["image"].astype(np.int64), track["index"].astype(np.int64),
        )  # fmt: skip
    reader.finish()
    return points


# Writing ---------------------------------------------------------------------------------------------------
def write_model(folder: str | Path, model: ColmapModel, binary: bool = True) -> Path:
    """Writes a COLMAP sparse model (``.bin`` or ``.txt``) into ``folder``; returns ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    if binary:
        parts = (("cameras", _cameras_bin(model)), ("images", _images_bin(model)), ("points3D", _points_bin(model)))
        for name, data in parts:
            with atomic_path(folder / f"{name}.bin") as temporary:
                temporary.write_bytes(data)
    else:
        atomic_write_text(folder / "cameras.txt", _cameras_txt(model))
        atomic_write_text(folder / "images.txt", _images_txt(model))
        atomic_write_text(folder / "points3D.txt", _points_txt(model))
    return folder


def _cameras_txt(model: ColmapModel) -> str:
    lines = ["# Camera list with one line of data per camera:", "#   CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]"]
    for c in model.cameras.values():
        lines.append(" ".join([str(c.id), c.model, str(c.width), str(c.height), *(repr(float(p)) for p in c.params)]))
    return "\n".join(lines) + "\n"


def _images_txt(model: ColmapModel) -> str:
    lines = [
        "# Image list with two lines of data per image:",
        "#   IMAGE_ID, QW, QX, QY, QZ, TX, TY, TZ, CAMERA_ID, NAME",
        "#   POINTS2D[] as (X, Y, POINT3D_ID)",
    ]
    for im in model.images.values():
        pose = [repr(float(v)) for v in (*im.qvec, *im.tvec)]
        lines.append(" ".join([str(im.id), *pose, str(im.camera_id), im.name]))
        lines.append(" ".join(f"{x!r} {y!r} {int(p)}" for (x, y), p in zip(im.xys.tolist(), im.point3d_ids)))
    return "\n".join(lines) + "\n"


def _points_txt(model: ColmapModel) -> str:
    lines = ["# 3D point list with one line of data per point:",
             "#   POINT3D_ID, X, Y, Z, R, G, B, ERROR, TRACK[] as (IMAGE_ID, POINT2D_IDX)"]  # fmt: skip
    for p in model.points.values():
        track = " ".join(f"{int(i)} {int(k)}" for i, k in zip(p.image_ids, p.point2d_idxs))
        values = [str(p.id), *(repr(float(v)) for v in p.xyz), *(str(int(v)) for v in p.rgb), repr(float(p.error))]
        lines.append(" ".join(values + ([track] if track else [])))
    return "\n".join(lines) + "\n"


def _cameras_bin(model: ColmapModel) -> bytes:
    out = [struct.pack("<Q", len(model.cameras))]
    for c in model.cameras.values():
        out.append(struct.pack("<iiQQ", c.id, CAMERA_MODELS[c.model][0], c.width, c.height))
        out.append(np.asarray(c.params, dtype="<f8").tobytes())
    return b"".join(out)


def _images_bin(model: ColmapModel) -> bytes:
    out = [struct.pack("<Q", len(model.images))]
    for im in model.images.values():
        out.append(struct.pack("<i7di", im.id, *im.qvec, *im.tvec, im.camera_id))
        out.append(im.name.encode("utf-8") + b"\x00")
        table = np.zeros(len(im.point3d_ids), dtype=[("x", "<f8"), ("y", "<f8"), ("id", "<i8")])
        table["x"], table["y"], table["id"] = im.xys[:, 0], im.xys[:, 1], im.point3d_ids
        out.append(struct.pack("<Q", len(table)) + table.tobytes())
    return b"".join(out)


def _points_bin(model: ColmapModel) -> bytes:
    out = [struct.pack("<Q", len(model.points))]
    for p in model.points.values():
        out.append(struct.pack("<Q3d3BdQ", p.id, *p.xyz, *(int(v) for v in p.rgb), p.error, len(p.image_ids)))
        track = np.zeros(len(p.image_ids), dtype=[("image", "<i4"), ("index", "<i4")])
        track["image"], track["index"] = p.image_ids, p.point2d_idxs
        out.append(track.tobytes())
    return b"".join(out)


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
