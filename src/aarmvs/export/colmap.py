"""A reconstruction as a COLMAP dense workspace (``aarmvs export --format colmap``).

The layout of ``colmap image_undistorter`` followed by ``patch_match_stereo`` and ``stereo_fusion``,
so that COLMAP's ``poisson_mesher`` / ``delaunay_mesher`` and OpenMVS's ``InterfaceCOLMAP`` take it::

    images/NAME                          the images at the depth maps' resolution (NAME = 00000000.png)
    sparse/cameras|images|points3D.bin   PINHOLE cameras, poses, and a subset of the fused points with
    sparse/*.txt                         their tracks (the same model as text, which older tools read)
    stereo/depth_maps/NAME.geometric.bin     depth (z, scene units) in COLMAP's array format; 0 = none
    stereo/normal_maps/NAME.geometric.bin    unit normals in the camera frame, facing the camera
    stereo/patch-match.cfg  stereo/fusion.cfg   each image's source images (from pair.txt)
    fused.ply  fused.ply.vis             the fused cloud and, per point, the images that see it
    photos.txt                           for photos through SfM: NAME and the user's photo, per line

Depth maps are the network's, with the pixels that filtering rejected set to 0 (``filtered``), as
COLMAP's geometric maps are after its consistency check. A point is seen by an image when it projects
inside it in front of the camera and that image's (filtered) depth there agrees within
``visibility_tolerance`` (relative).

COLMAP's array format (``mvs/mat.h``): the text ``WIDTH&HEIGHT&CHANNELS&`` then float32 little-endian
values, channel after channel, each row-major. It is written here: pycolmap 4.2's ``NormalMap.from_array``
stores an ``(H, W, 3)`` array pixel-interleaved, which COLMAP's own fusion then reads as scrambled normals.
"""

from __future__ import annotations

import shutil
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from aarmvs.errors import AarmvsError, file_error
from aarmvs.io.atomic import atomic_folder, atomic_path, atomic_write_text
from aarmvs.io.manifest import check_output_folder, write_manifest
from aarmvs.io.reconstruction import Reconstruction, ReconstructionView, read_reconstruction
from aarmvs.io.images import read_image
from aarmvs.geometry.normals import depth_normals
from aarmvs.io.layout import OutputLayout
from aarmvs.io.importers.colmap import ColmapCamera, ColmapImage, ColmapModel, ColmapPoint, rotation_to_quaternion
from aarmvs.io.importers.colmap import write_model
from aarmvs.export.options import ColmapExportOptions
from aarmvs.progress import progress_bar


#: ``IMAGE_NAME PHOTO_NAME`` per line, for photos through SfM.
PHOTOS_FILE = "photos.txt"


@dataclass(frozen=True)
class ColmapExport:
    workspace: Path
    images: int
    points: int
    unseen_points: int
    photos: dict[int, str] = field(default_factory=dict)
    """The user's photo of each view (``photos.txt`` in the workspace), where known."""


def write_colmap_array(path: Path, array: np.ndarray) -> None:
    """An ``(H, W)`` or ``(H, W, C)`` float array in COLMAP's array format, atomically."""
    values = np.asarray(array, dtype="<f4")
    values = values[..., None] if values.ndim == 2 else values
    height, width, channels = values.shape
    header = f"{width}&{height}&{channels}&".encode("ascii")
    with atomic_path(path) as temporary:
        temporary.write_bytes(header + np.ascontiguousarray(values.transpose(2, 0, 1)).tobytes())


def read_colmap_array(path: Path) -> np.ndarray:
    """A COLMAP array file as ``(H, W)`` (one channel) or ``(H, W, C)`` float32."""
    data = Path(path).read_bytes()
    try:
        fields, offset = [], 0
        for _ in range(3):
            end = data.index(b"&", offset)
            fields.append(int(data[offset:end]))
            offset = end + 1
        width, height, channels = fields
        values = np.frombuffer(data, dtype="<f4", offset=offset).reshape(channels, height, width)
    except ValueError as error:
        raise file_error(path, f"not a COLMAP array file ({error})") from None
    return values[0].copy() if channels == 1 else values.transpose(1, 2, 0).copy()


def image_name(view: ReconstructionView) -> str:
    return f"{view.name}.png"


def exported_depth(view: ReconstructionView, root: Path, filtered: bool) -> np.ndarray:
    """The view's depth map as exported: non-finite and (when ``filtered``) rejected pixels are 0."""
    depth = view.depth()
    if depth is None:
        raise file_error(view.depth_path, "no depth map for this view (run `aarmvs reconstruct` first)")
    depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float32)
    mask_path = OutputLayout(root).mask(view.id)
    if filtered:
        if not mask_path.is_file():
            raise file_error(mask_path, "no filtering mask (fusion has not run); export with --unfiltered")
        keep = read_image(mask_path)[..., 0] > 127
        if keep.shape != depth.shape:
            raise file_error(mask_path, f"mask is {keep.shape[1]}x{keep.shape[0]}, the depth map "
                                        f"{depth.shape[1]}x{depth.shape[0]}")
        depth = np.where(keep, depth, 0.0).astype(np.float32)
    return depth


def camera_normals(depth: np.ndarray, view: ReconstructionView) -> np.ndarray:
    """``(H, W, 3)`` unit camera-frame normals facing the camera; 0 where the depth is 0."""
    import torch

    camera = view.camera
    camera_points = camera.world_to_camera(camera.backproject(depth))
    tensor = torch.from_numpy(np.ascontiguousarray(camera_points.transpose(2, 0, 1), dtype=np.float32))
    valid = depth > 0
    normals = depth_normals(tensor, torch.from_numpy(valid), (camera.K[0, 0], camera.K[1, 1])).numpy()
    return np.where(valid[..., None], normals.transpose(1, 2, 0), 0.0).astype(np.float32)


def point_visibility(points: np.ndarray, reconstruction: Reconstruction, depths: dict[int, np.ndarray],
                     tolerance: float) -> list[np.ndarray]:
    """Per view (in ``depths`` order), the indices of the points it sees (agreeing depth, in the image)."""
    seen = []
    for view_id, depth in depths.items():
        camera = reconstruction.views[view_id].camera
        uv, z = camera.project(points)
        columns, rows = np.round(uv[:, 0]).astype(np.int64), np.round(uv[:, 1]).astype(np.int64)
        inside = (z > 0) & (columns >= 0) & (columns < depth.shape[1]) & (rows >= 0) & (rows < depth.shape[0])
        index = np.flatnonzero(inside)
        there = depth[rows[index], columns[index]]
        agree = (there > 0) & (np.abs(there - z[index]) <= tolerance * z[index])
        seen.append(index[agree])
    return seen


def visibility_records(seen: list[np.ndarray], count: int) -> np.ndarray:
    """The uint32 body of ``fused.ply.vis``: per point its number of images, then their indices (ascending)."""
    points = np.concatenate([np.asarray(indices, np.int64) for indices in seen]) if seen else np.zeros(0, np.int64)
    images = np.concatenate([np.full(len(indices), k, np.int64) for k, indices in enumerate(seen)]) \
        if seen else np.zeros(0, np.int64)
    order = np.lexsort((images, points))
    points, images = points[order], images[order]
    counts = np.bincount(points, minlength=count)
    starts = np.concatenate([[0], np.cumsum(counts + 1)[:-1]])  # where each point's record begins
    records = np.zeros(count + len(points), dtype="<u4")
    records[starts] = counts
    rank = np.arange(len(points)) - np.concatenate([[0], np.cumsum(counts)[:-1]])[points]
    records[starts[points] + 1 + rank] = images
    return records


def write_vis(path: Path, seen: list[np.ndarray], count: int) -> None:
    """``fused.ply.vis``: uint64 point count, then per point a uint32 count and uint32 image indices."""
    with atomic_path(path) as temporary:
        temporary.write_bytes(struct.pack("<Q", count) + visibility_records(seen, count).tobytes())


def sparse_model(reconstruction: Reconstruction, views: list[ReconstructionView], cloud, seen: list[np.ndarray],
                 options: ColmapExportOptions):
    """Cameras, posed images and a random subset of the fused points with their tracks."""
    rng = np.random.default_rng(0)
    chosen = np.sort(rng.choice(len(cloud), size=min(options.sparse_points, len(cloud)), replace=False))
    point_ids = {int(p): k + 1 for k, p in enumerate(chosen)}
    cameras, images = {}, {}
    tracks: dict[int, list[tuple[int, int]]] = {k: [] for k in point_ids.values()}
    for number, (view, indices) in enumerate(zip(views, seen), start=1):
        camera = view.camera
        K = camera.K
        cameras[number] = ColmapCamera(number, "PINHOLE", camera.width, camera.height,
                                       np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]]))
        observed = indices[np.isin(indices, chosen)]
        uv, _ = camera.project(cloud.points[observed])
        ids = np.array([point_ids[int(p)] for p in observed], dtype=np.int64)
        for point2d_index, point_id in enumerate(ids.tolist()):
            tracks[point_id].append((number, point2d_index))
        images[number] = ColmapImage(number, rotation_to_quaternion(camera.R), camera.t.copy(), number,
                                     image_name(view), uv.astype(np.float64), ids)
    colors = cloud.colors if cloud.colors is not None else np.full((len(cloud), 3), 128, np.uint8)
    points = {}
    for source, point_id in point_ids.items():
        track = np.array(tracks[point_id], dtype=np.int64).reshape(-1, 2)
        points[point_id] = ColmapPoint(point_id, np.asarray(cloud.points[source], np.float64), colors[source], 0.0,
                                       track[:, 0], track[:, 1])
    return ColmapModel(cameras, images, points)


def stereo_configs(reconstruction: Reconstruction, views: list[ReconstructionView]) -> tuple[str, str]:
    """``patch-match.cfg`` (each image, then its source images) and ``fusion.cfg`` (the images)."""
    names = {view.id: image_name(view) for view in views}
    patch_match = []
    for view in views:
        sources = [names[s] for s, _ in reconstruction.pairs.get(view.id, []) if s in names]
        patch_match += [names[view.id], ", ".join(sources) if sources else "__all__"]
    return "\n".join(patch_match) + "\n", "\n".join(names[v.id] for v in views) + "\n"


def export_colmap(folder: str | Path, workspace: str | Path, options: ColmapExportOptions | None = None,
                  show_progress: bool = True) -> ColmapExport:
    """Writes the COLMAP dense workspace of the reconstruction in ``folder`` to ``workspace`` (as a whole)."""
    options = (options or ColmapExportOptions()).validate()
    folder, workspace = Path(folder), Path(workspace)
    check_output_folder(workspace, "colmap workspace", inputs=[folder])  # a workspace of its own is replaced whole
    reconstruction = read_reconstruction(folder)
    cloud = reconstruction.fused_cloud()
    views = [reconstruction.views[v] for v in sorted(reconstruction.views)]
    depths = {view.id: exported_depth(view, folder, options.filtered) for view in views}
    with atomic_folder(workspace) as staging:
        write_manifest(staging, "colmap workspace")
        for view in progress_bar(views, desc="export", enabled=show_progress):
            name = image_name(view)
            (staging / "images").mkdir(exist_ok=True)
            shutil.copyfile(view.image_path, staging / "images" / name)
            depth = depths[view.id]
            for kind, array in (("depth_maps", depth), ("normal_maps", camera_normals(depth, view))):
                write_colmap_array(staging / "stereo" / kind / f"{name}.geometric.bin", array)
        seen = point_visibility(cloud.points, reconstruction, depths, options.visibility_tolerance)
        model = sparse_model(reconstruction, views, cloud, seen, options)
        write_model(staging / "sparse", model, binary=True)
        write_model(staging / "sparse", model, binary=False)
        patch_match, fusion = stereo_configs(reconstruction, views)
        atomic_write_text(staging / "stereo" / "patch-match.cfg", patch_match)
        atomic_write_text(staging / "stereo" / "fusion.cfg", fusion)
        shutil.copyfile(OutputLayout(folder).fused_cloud, staging / "fused.ply")
        write_vis(staging / "fused.ply.vis", seen, len(cloud))
        photos = {view.id: view.photo for view in views if view.photo}
        if photos:  # COLMAP's image names stay the view files'; this says which photo each one is
            atomic_write_text(staging / PHOTOS_FILE, "".join(f"{image_name(reconstruction.views[v])} {name}\n"
                                                            for v, name in sorted(photos.items())))
    unseen = len(cloud) - len(np.unique(np.concatenate(seen))) if seen else len(cloud)
    return ColmapExport(workspace, len(views), len(cloud), int(unseen), photos)
