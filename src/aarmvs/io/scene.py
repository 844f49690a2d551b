"""Scenes on disk: views (image, camera, depth range) and the view-selection pairs.

Two layouts are read, and the first is written:

* MVSNet (DTU, Tanks and Temples): ``images/%08d.jpg|png``, ``cams/%08d_cam.txt``, ``pair.txt``.
* BlendedMVS: ``blended_images/%08d.jpg`` (``%08d_masked.jpg`` files are ignored),
  ``cams/%08d_cam.txt``, ``cams/pair.txt``.

A view's :class:`~aarmvs.geometry.camera.Camera` has the size of its image file (read from the
header); the cam file's intrinsics are taken to be at that resolution, as in both layouts.
"""

from __future__ import annotations

import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from aarmvs.errors import AarmvsError, file_error
from aarmvs.geometry.camera import Camera
from aarmvs.io.atomic import atomic_path, atomic_write_text
from aarmvs.io.cams import check_depth_range, format_cam, read_cam
from aarmvs.io.images import image_size, read_image, write_image
from aarmvs.io.pairs import Pairs, read_pair_file, write_pairs

_IMAGE_NAME = re.compile(r"^(\d+)\.(jpg|jpeg|png)$", re.IGNORECASE)
_CAM_NAME = re.compile(r"^(\d+)_cam\.txt$")
# Source suffixes write_scene copies byte for byte, and the suffix of the copy; other images are
# converted to PNG.
_COPIED_SUFFIXES = {".jpg": ".jpg", ".jpeg": ".jpg", ".png": ".png"}


@dataclass(frozen=True)
class View:
    """One calibrated image: its camera at the image file's resolution and its depth range."""

    id: int
    image_path: Path
    camera: Camera
    depth_min: float
    depth_interval: float
    num_depth: int | None = None
    depth_max: float | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "image_path", Path(self.image_path))
        check_depth_range(self.depth_min, self.depth_interval, self.depth_max, f"view {self.id}")


@dataclass
class Scene:
    """Views by id and, per reference view, its ranked source views ``[(src_id, score)]``."""

    root: Path
    views: dict[int, View]
    pairs: Pairs = field(default_factory=dict)
    absent: tuple[int, ...] = ()
    """Views the pair file names that have no image, left out of ``pairs`` (``read_scene(partial=True)``)."""

    def __post_init__(self) -> None:
        self.root = Path(self.root)
        for ref, sources in self.pairs.items():
            for view_id in [ref] + [src for src, _ in sources]:
                if view_id not in self.views:
                    raise AarmvsError(f"{self.root}: the pairs name view {view_id}, which the scene does not have")

    @property
    def view_ids(self) -> list[int]:
        """All view ids, ascending."""
        return sorted(self.views)

    def sources(self, ref_id: int, n: int) -> list[int]:
        """The first ``n`` source views of ``ref_id`` in pair order (fewer if there are fewer)."""
        if ref_id not in self.views:
            raise AarmvsError(f"{self.root}: no view {ref_id} in this scene")
        ranked = self.pairs.get(ref_id, [])
        if not ranked:
            raise AarmvsError(f"{self.root}: view {ref_id} has no source views in the pair list")
        return [src for src, _ in ranked[: max(int(n), 0)]]

    def load_image(self, view_id: int) -> np.ndarray:
        """The view's image as ``(H, W, 3)`` uint8, checked against the camera size."""
        view = self.views[view_id]
        image = read_image(view.image_path)
        if image.dtype != np.uint8:
            raise file_error(view.image_path, f"expected an 8-bit image, got {image.dtype}")
        if image.shape[:2] != (view.camera.height, view.camera.width):
            raise file_error(
                view.image_path,
                f"image is {image.shape[1]}x{image.shape[0]}, camera expects {view.camera.width}x{view.camera.height}",
            )
        return image


# Reading -----------------------------------------------------------------------------------------------
def read_scene(root: str | Path, partial: bool = False) -> Scene:
    """Reads an MVSNet- or BlendedMVS-layout scene folder, checking that every part fits together.

    With ``partial`` (the output of a run over some reference views, ``--ref-views``, holds only their
    images and cams beside the whole scene's pair file), views the pair file names without an image are
    left out of the pairs and listed in :attr:`Scene.absent` instead of refused."""
    root = Path(root)
    if not root.is_dir():
        raise file_error(root, "scene folder does not exist")
    if (root / "blended_images").is_dir():
        image_dir, pair_path = root / "blended_images", root / "cams" / "pair.txt"
    elif (root / "images").is_dir():
        image_dir, pair_path = root / "images", root / "pair.txt"
        if not pair_path.exists() and (root / "cams" / "pair.txt").exists():
            pair_path = root / "cams" / "pair.txt"
    else:
        raise file_error(root, "not a scene folder: no images/ (MVSNet) or blended_images/ (BlendedMVS) folder")
    cam_dir = root / "cams"
    if not cam_dir.is_dir():
        raise file_error(root, "missing cams/ folder")
    images = _numbered_files(image_dir, _IMAGE_NAME)
    cams = _numbered_files(cam_dir, _CAM_NAME)
    if not images:
        raise file_error(image_dir, "no images named like 00000000.jpg or 00000000.png")
    _check_matching_views(root, image_dir, images, cams)
    views = {view_id: _read_view(view_id, images[view_id], cams[view_id]) for view_id in sorted(images)}
    if not pair_path.exists():
        raise file_error(pair_path, "missing pair file (view selection)")
    pairs = _read_checked_pairs(pair_path, image_dir, views, partial)
    named = set(pairs) | {src for sources in pairs.values() for src, _ in sources}
    absent = tuple(sorted(named - set(views)))
    pairs = {ref: [(src, score) for src, score in sources if src in views]
             for ref, sources in pairs.items() if ref in views}
    return Scene(root, views, pairs, absent)


def _numbered_files(folder: Path, pattern: re.Pattern) -> dict[int, Path]:
    """``{id: path}`` of the files in ``folder`` whose names match ``pattern`` (group 1 is the id)."""
    found: dict[int, Path] = {}
    for path in sorted(folder.iterdir()):
        match = pattern.match(path.name)
        if match is None or not path.is_file():
            continue
        view_id = int(match.group(1))
        if view_id in found:
            raise file_error(folder, f"view {view_id} has two files: {found[view_id].name} and {path.name}")
        found[view_id] = path
    return found


def _check_matching_views(root: Path, image_dir: Path, images: dict[int, Path], cams: dict[int, Path]) -> None:
    for view_id in sorted(set(images) - set(cams)):
        image = f"{image_dir.name}/{images[view_id].name}"
        raise file_error(root, f"view {view_id} has an image ({image}) but no cams/{view_id:08d}_cam.txt")
    for view_id in sorted(set(cams) - set(images)):
        cam = cams[view_id].name
        raise file_error(root, f"view {view_id} has a cam file ({cam}) but no image in {image_dir.name}/")


def _read_view(view_id: int, image_path: Path, cam_path: Path) -> View:
    cam = read_cam(cam_path)
    width, height = image_size(image_path)
    camera = Camera.from_extrinsic(cam.intrinsic, cam.extrinsic, width, height)
    return View(view_id, image_path, camera, cam.depth_min, cam.depth_interval, cam.num_depth, cam.depth_max)


def _read_checked_pairs(pair_path: Path, image_dir: Path, views: dict[int, View], partial: bool) -> Pairs:
    """The pair file's pairs; unless ``partial``, every view they name must have an image."""
    pair_file = read_pair_file(pair_path)
    for ref, sources in pair_file.pairs.items() if not partial else ():
        if ref not in views:
            line = pair_file.ref_lines[ref]
            raise file_error(pair_path, f"line {line} names view {ref}, which has no image in {image_dir.name}/")
        for src, _ in sources:
            if src not in views:
                line = pair_file.source_lines[ref]
                raise file_error(pair_path, f"line {line} names view {src}, which has no image in {image_dir.name}/")
    return pair_file.pairs


# Writing -----------------------------------------------------------------------------------------------
def write_scene(root: str | Path, scene: Scene, images: dict[int, np.ndarray] | None = None) -> Path:
    """Writes ``scene`` in the MVSNet layout under ``root`` and returns ``root``.

    Images come from ``images`` (written as PNG) where given, else the view's image file is copied
    (JPEG and PNG byte for byte, other formats converted to PNG). Refuses to write into a folder
    that already holds views of another scene.
    """
    root = Path(root)
    images = images or {}
    _refuse_foreign_views(root, scene)
    cam_texts = _checked_cam_texts(scene)
    for view_id in scene.view_ids:
        _check_view_image(scene.views[view_id], images.get(view_id))
    for view_id in scene.view_ids:
        _write_view_image(root, scene.views[view_id], images.get(view_id))
        atomic_write_text(root / "cams" / f"{view_id:08d}_cam.txt", cam_texts[view_id])
    write_pairs(root / "pair.txt", scene.pairs)
    return root


def _checked_cam_texts(scene: Scene) -> dict[int, str]:
    """Every view's cam file text, all checked before the first file is written; errors name the view
    and its source image."""
    texts = {}
    for view_id in scene.view_ids:
        view = scene.views[view_id]
        where = f"view {view_id} (image {view.image_path})"
        camera = view.camera
        texts[view_id] = format_cam(where, camera.extrinsic, camera.K, view.depth_min, view.depth_interval,
                                    view.num_depth, view.depth_max)
    return texts


def _check_view_image(view: View, array: np.ndarray | None) -> None:
    """The image of ``view`` decodes completely (no truncated file) and has the camera's size."""
    if array is not None:
        if array.shape[:2] != (view.camera.height, view.camera.width):
            raise AarmvsError(
                f"view {view.id}: image array is {array.shape[1]}x{array.shape[0]}, "
                f"camera is {view.camera.width}x{view.camera.height}"
            )
        return
    height, width = read_image(view.image_path).shape[:2]
    if (width, height) != view.camera.size:
        camera = f"{view.camera.width}x{view.camera.height}"
        raise file_error(view.image_path, f"image is {width}x{height}, camera is {camera}")


def _refuse_foreign_views(root: Path, scene: Scene) -> None:
    for folder, pattern in ((root / "images", _IMAGE_NAME), (root / "cams", _CAM_NAME)):
        if not folder.is_dir():
            continue
        for path in folder.iterdir():
            match = pattern.match(path.name)
            if match and int(match.group(1)) not in scene.views:
                problem = f"already holds {path.name}, which is not a view of this scene; use an empty folder"
                raise file_error(folder, problem)


def _write_view_image(root: Path, view: View, array: np.ndarray | None) -> None:
    copied_suffix = _COPIED_SUFFIXES.get(view.image_path.suffix.lower())
    target = root / "images" / f"{view.id:08d}{copied_suffix if array is None and copied_suffix else '.png'}"
    _write_image_file(target, view, array)
    _remove_other_suffixes(target)


def _write_image_file(target: Path, view: View, array: np.ndarray | None) -> None:
    """Writes (or copies) a view's image, checked by :func:`_check_view_image` before."""
    if array is not None:
        write_image(target, array)
        return
    if target.exists() and target.resolve() == view.image_path.resolve():
        return
    if target.suffix == _COPIED_SUFFIXES.get(view.image_path.suffix.lower()):
        with atomic_path(target) as temporary:
            shutil.copyfile(view.image_path, temporary)
    else:
        write_image(target, read_image(view.image_path))


def _remove_other_suffixes(target: Path) -> None:
    """Removes an older image of the same view with another suffix, so each view has one image."""
    for suffix in (".jpg", ".jpeg", ".png", ".JPG", ".PNG"):
        other = target.with_suffix(suffix)
        if other != target and other.exists():
            other.unlink()
