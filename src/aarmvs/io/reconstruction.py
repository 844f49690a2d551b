"""A finished reconstruction (``aarmvs reconstruct`` output) or a scene, read for viewing and hand-off.

The output folder of ``reconstruct`` is itself an MVSNet-layout scene (``images/``, ``cams/``,
``pair.txt``) with ``depth/``, ``confidence/`` and ``fused.ply`` beside it; a plain scene folder
has the first three and maybe ``gt/points.ply``. Images and maps are read only when asked for.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from aarmvs.errors import file_error
from aarmvs.geometry.camera import Camera
from aarmvs.io.pairs import Pairs
from aarmvs.io.images import read_image
from aarmvs.io.layout import OutputLayout
from aarmvs.io.ply import check_usable_cloud, read_ply
from aarmvs.io.scene import read_scene
from aarmvs.io.pfm import read_pfm
from aarmvs.io.photo_names import photo_names

GROUND_TRUTH_CLOUD = Path("gt") / "points.ply"


@dataclass(frozen=True)
class ReconstructionView:
    """One view: its camera at the image's resolution and the files of its image and maps."""

    id: int
    camera: Camera
    image_path: Path
    depth_path: Path
    confidence_path: Path
    depth_range: tuple[float, float] | None = None
    """The sweep's first and last depth (the report's colour range), when the cam file has its far end."""
    photo: str | None = None
    """The user's photo the view came from (photos through SfM), else None."""

    @property
    def name(self) -> str:
        """The view's file number (``00000003``), as its files are named."""
        return f"{self.id:08d}"

    @property
    def label(self) -> str:
        """What people read: the photo's name where known (``000010.png``), else the file number."""
        return self.photo or self.name

    def image(self) -> np.ndarray:
        return read_image(self.image_path)

    def depth(self) -> np.ndarray | None:
        """The depth map ``(H, W)`` float32, or None when the view has none."""
        return _read_map(self.depth_path)

    def confidence(self) -> np.ndarray | None:
        """The confidence map ``(H, W)`` float32, or None when the view has none."""
        return _read_map(self.confidence_path)


@dataclass(frozen=True)
class Reconstruction:
    """The views of a folder and where its clouds are."""

    root: Path
    views: dict[int, ReconstructionView]
    pairs: Pairs

    @property
    def cloud_path(self) -> Path | None:
        """``fused.ply``, else the ground-truth points of a scene, else None."""
        for path in (OutputLayout(self.root).fused_cloud, self.root / GROUND_TRUTH_CLOUD):
            if path.is_file():
                return path
        return None

    def error_cloud_paths(self) -> dict[str, Path]:
        """The evaluation's error-coloured clouds that exist, by label."""
        return {label: path for label, path in OutputLayout(self.root).error_clouds().items() if path.is_file()}

    def fused_cloud(self):
        """``fused.ply`` as a :class:`aarmvs.io.ply.PointCloud`; a clear error when it is missing."""
        path = OutputLayout(self.root).fused_cloud
        if not path.is_file():
            raise file_error(path, "no fused point cloud (run `aarmvs reconstruct` into this folder first)")
        return check_usable_cloud(read_ply(path), path)


def read_reconstruction(root: str | Path) -> Reconstruction:
    """Reads the cameras and file layout of a reconstruction or scene folder."""
    root = Path(root)
    if not root.is_dir():
        raise file_error(root, "folder does not exist")
    scene = read_scene(root)
    layout = OutputLayout(root)
    photos = photo_names(root)
    views = {
        view_id: ReconstructionView(view_id, view.camera, view.image_path, layout.depth(view_id),
                                    layout.confidence(view_id),
                                    None if view.depth_max is None else (view.depth_min, view.depth_max),
                                    photos.get(view_id))
        for view_id, view in scene.views.items()
    }
    return Reconstruction(root, views, scene.pairs)


def _read_map(path: Path) -> np.ndarray | None:
    if not path.is_file():
        return None
    return np.ascontiguousarray(read_pfm(path), dtype=np.float32)
