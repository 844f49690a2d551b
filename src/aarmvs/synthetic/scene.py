"""Synthetic multi-view scenes with exact ground truth, written in the MVSNet layout.

``generate_scene(out_dir)`` renders a DTU-like table-top scene (:mod:`aarmvs.synthetic.layout`) and
writes::

    images/%08d.png        the views (2x2 supersampled colour)
    cams/%08d_cam.txt      MVSNet cam files (K at the image size, world-to-camera, depth range)
    pair.txt               view selection (see select_sources)
    gt/depth/%08d.pfm      camera-frame z of the surface hit at each pixel centre (mm; 0 = none)
    gt/mask/%08d.png       255 where the pixel-centre ray hits a surface, else 0
    gt/points.ply          surface points seen by >= 2 views, with colours and normals (deduplicated)
    gt/scene.json          the objects, materials, light, cameras and options

Everything is deterministic for a seed. The folder appears atomically: it is rendered into a
temporary sibling folder that is renamed onto ``out_dir`` at the end.

Depth range in the cam files: DTU's standard ``425 mm, 2.5 mm x 192`` when it covers the view's
ground-truth depths with a 2-3% margin; otherwise the interval (and, if needed, the minimum) grows
until 192 hypotheses cover them.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from aarmvs.geometry.camera import Camera
from aarmvs.io.atomic import atomic_folder, atomic_write_text
from aarmvs.io.manifest import check_output_folder, write_manifest
from aarmvs.io.cams import write_cam
from aarmvs.io.images import write_image
from aarmvs.io.pairs import Pairs, write_pairs
from aarmvs.io.pfm import write_pfm
from aarmvs.io.ply import write_ply
from aarmvs.synthetic.layout import build_scene_model, camera_rig
from aarmvs.synthetic.options import SynthOptions
from aarmvs.synthetic.render import RenderedView, SceneModel, render_view
from aarmvs.synthetic.shapes import right_multiply

#: DTU's standard cam-file depth range.
DTU_DEPTH_MIN, DTU_DEPTH_INTERVAL = 425.0, 2.5


#: The small default of fast tests.
SMALL = SynthOptions(views=5, size=(320, 256))


def generate_scene(
    out_dir: str | Path,
    views: int = 7,
    size: tuple[int, int] = (640, 512),
    seed: int = 0,
    options: SynthOptions | None = None,
    overwrite: bool = False,
) -> Path:
    """Renders and writes a synthetic scene (see the module docstring); returns ``out_dir``.

    ``options`` overrides ``views``, ``size`` and ``seed`` when given. Raises :class:`AarmvsError`
    unless ``out_dir`` is new, empty, or a scene aarmvs wrote and ``overwrite`` is given
    (:func:`aarmvs.io.manifest.check_output_folder`).
    """
    options = (options or SynthOptions(views=views, size=tuple(size), seed=seed)).validate()
    out_dir = Path(out_dir)
    check_output_folder(out_dir, "scene", overwrite=overwrite, replaced_whole=True)
    with atomic_folder(out_dir) as staging:
        write_manifest(staging, "scene")
        _write_scene(staging, options)
    return out_dir


def _write_scene(root: Path, options: SynthOptions) -> None:
    model = build_scene_model(options.seed)
    cameras = camera_rig(options.views, options.size, options.seed, options.rig)
    rendered = [render_view(model, camera, options.supersample) for camera in cameras]
    for view_id, (camera, view) in enumerate(zip(cameras, rendered)):
        name = f"{view_id:08d}"
        write_image(root / "images" / f"{name}.png", view.image)
        depth_min, interval = cam_depth_range(view.depth[view.mask], options.num_depth)
        write_cam(root / "cams" / f"{name}_cam.txt", camera.extrinsic, camera.K, depth_min, interval,
                  num_depth=options.num_depth)
        write_pfm(root / "gt" / "depth" / f"{name}.pfm", view.depth)
        write_image(root / "gt" / "mask" / f"{name}.png", (view.mask * 255).astype(np.uint8))
    depths = [view.depth for view in rendered]
    write_pairs(root / "pair.txt", select_sources(cameras, depths, options.max_sources))
    points, colours, normals = ground_truth_points(cameras, rendered, options.point_voxel, options.point_min_views)
    write_ply(root / "gt" / "points.ply", points, colours, normals)
    atomic_write_text(root / "gt" / "scene.json", json.dumps(describe(model, cameras, options), indent=1) + "\n")


def cam_depth_range(depths: np.ndarray, num_depth: int) -> tuple[float, float]:
    """``(depth_min, interval)`` for a cam file whose ``num_depth`` hypotheses cover ``depths``."""
    if depths.size == 0:
        return DTU_DEPTH_MIN, DTU_DEPTH_INTERVAL
    low = min(DTU_DEPTH_MIN, 5.0 * math.floor(0.97 * float(depths.min()) / 5.0))
    high = 1.02 * float(depths.max())
    interval = max(DTU_DEPTH_INTERVAL, 0.05 * math.ceil((high - low) / (num_depth - 1) / 0.05))
    return low, round(interval, 2)


# View selection -------------------------------------------------------------------------------------
def triangulation_weight(angle_deg: np.ndarray, theta0: float = 5.0, sigma1: float = 1.0, sigma2: float = 10.0):
    """MVSNet's view-selection weight of a triangulation angle: a Gaussian peaked at ``theta0``,
    narrow (``sigma1``) below it and wide (``sigma2``) above it."""
    sigma = np.where(angle_deg <= theta0, sigma1, sigma2)
    return np.exp(-((angle_deg - theta0) ** 2) / (2 * sigma**2))


def seen_by(points: np.ndarray, camera: Camera, depth: np.ndarray, tolerance: float = 0.01) -> np.ndarray:
    """Whether ``camera`` sees each world point ``(N, 3)``: it projects inside the image and the
    ground-truth ``depth`` at the nearest pixel agrees with its depth within ``tolerance`` (relative)."""
    pixels = right_multiply(right_multiply(points, camera.R.T) + camera.t, camera.K.T)
    z = pixels[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        cols, rows = np.round(pixels[:, 0] / z), np.round(pixels[:, 1] / z)
    inside = (z > 0) & (cols >= 0) & (rows >= 0) & (cols < camera.width) & (rows < camera.height)
    observed = depth[rows[inside].astype(int), cols[inside].astype(int)]
    seen = np.zeros(len(points), dtype=bool)
    seen[inside] = (observed > 0) & (np.abs(observed - z[inside]) <= tolerance * z[inside])
    return seen


def views_seeing(points: np.ndarray, cameras: list[Camera], depths: list[np.ndarray]) -> np.ndarray:
    """How many of the views see each world point (:func:`seen_by`)."""
    count = np.zeros(len(points), dtype=np.int32)
    for camera, depth in zip(cameras, depths):
        count += seen_by(points, camera, depth)
    return count


def select_sources(cameras: list[Camera], depths: list[np.ndarray], max_sources: int, stride: int = 8) -> Pairs:
    """Source views per reference view, best first, by MVSNet's score.

    The score of ``(i, j)`` sums :func:`triangulation_weight` of the angle between the rays from
    both camera centres over the ground-truth points of ``i`` (every ``stride``-th pixel) that
    ``j`` sees too. Views without a shared point are left out; at most ``max_sources`` are kept.
    """
    pairs: Pairs = {}
    for i, camera_i in enumerate(cameras):
        sub_depth = depths[i][::stride, ::stride]
        valid = sub_depth > 0
        points = camera_i.unproject(camera_i.pixel_grid()[::stride, ::stride][valid], sub_depth[valid])
        scores = []
        for j, camera_j in enumerate(cameras):
            if j == i:
                continue
            seen = seen_by(points, camera_j, depths[j])
            ray_i = camera_i.center - points[seen]
            ray_j = camera_j.center - points[seen]
            cosine = np.einsum("ij,ij->i", ray_i, ray_j) / (
                np.linalg.norm(ray_i, axis=1) * np.linalg.norm(ray_j, axis=1)
            )
            angle = np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0)))
            score = float(triangulation_weight(angle).sum())
            if score > 0:
                scores.append((j, round(score, 3)))
        scores.sort(key=lambda item: (-item[1], item[0]))
        pairs[i] = scores[:max_sources]
    return pairs


# Ground-truth points -------------------------------------------------------------------------------
def ground_truth_points(
    cameras: list[Camera], rendered: list[RenderedView], voxel_footprints: float, min_views: int = 2
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Visible surface points of all views, one per voxel: ``(points, sRGB colours uint8, normals)``.

    Every view's pixel-centre hits are taken (the ground-truth depth back-projected); points are
    deduplicated on a grid of ``voxel_footprints`` median pixel footprints (the first view wins)
    and kept where at least ``min_views`` views see them (:func:`views_seeing`): the surfaces
    multi-view stereo can reconstruct. A point's colour is its pixel's (the texture filtered to
    the pixel footprint there; the sub-sample average at object edges).
    """
    points = np.concatenate([view.points[view.mask] for view in rendered])
    if len(points) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), np.uint8), np.zeros((0, 3))
    colours = np.concatenate([view.image[view.mask] for view in rendered])
    normals = np.concatenate([view.normals[view.mask] for view in rendered])
    footprint = float(np.median(np.concatenate([view.footprint[view.mask] for view in rendered])))
    cells = np.floor(points / (voxel_footprints * footprint)).astype(np.int64)
    cells -= cells.min(axis=0)
    spans = cells.max(axis=0) + 1
    key = (cells[:, 0] * spans[1] + cells[:, 1]) * spans[2] + cells[:, 2]
    _, first = np.unique(key, return_index=True)
    first.sort()
    seen = views_seeing(points[first], cameras, [view.depth for view in rendered]) >= min_views
    keep = first[seen]
    return points[keep], colours[keep], normals[keep]


# Description -------------------------------------------------------------------------------------
def _jsonable(value):
    if isinstance(value, np.ndarray):
        return np.round(value, 9).tolist()
    if isinstance(value, tuple):
        return [_jsonable(v) for v in value]
    return value


def describe(model: SceneModel, cameras: list[Camera], options: SynthOptions) -> dict:
    """A JSON-ready description of the scene: units, options, light, objects and camera centres."""
    objects = []
    for obj in model.objects:
        geometry = {field.name: _jsonable(getattr(obj.primitive, field.name)) for field in dataclasses.fields(obj.primitive)}
        objects.append(
            {
                "name": obj.name,
                "role": obj.role,
                "type": type(obj.primitive).__name__.lower(),
                "geometry": geometry,
                "material": obj.material.to_json(),
                "casts_shadow": obj.casts_shadow,
            }
        )
    return {
        "units": "mm",
        "world": "z up; table top z = 0; x_local -> rotation @ x_local + centre",
        "options": _jsonable(dataclasses.asdict(options)),
        "lighting": _jsonable(dataclasses.asdict(model.lighting)),
        "background": list(model.background),
        "objects": objects,
        "camera_centres": [_jsonable(camera.center) for camera in cameras],
    }
