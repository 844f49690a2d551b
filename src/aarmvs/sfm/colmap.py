"""A folder of photos to an MVSNet-layout scene: structure from motion with pycolmap.

Steps (all under ``<scene_dir>/../sfm_work`` except the scene itself):

1. SIFT features and exhaustive matching into a COLMAP database (``pycolmap.extract_features``,
   ``pycolmap.match_exhaustive``); one shared camera when every photo has the same size;
2. incremental mapping (``pycolmap.incremental_mapping``); the model with the most registered images
   is kept;
3. undistortion to pinhole images (``pycolmap.undistort_images``, COLMAP layout ``images/`` +
   ``sparse/``);
4. conversion with the COLMAP importer (``aarmvs.io.importers.colmap``: depth ranges
   from the sparse points, view selection from shared points) and ``aarmvs.io.scene.write_scene``.

pycolmap is the optional extra ``aarmvs[colmap]``.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path

from aarmvs.errors import AarmvsError
from aarmvs.io.images import IMAGE_SUFFIXES, image_size
from aarmvs.io.importers.colmap import load_colmap
from aarmvs.io.importers.common import ImportOptions
from aarmvs.io.scene import write_scene
from aarmvs.pipeline.progress import log

@dataclass
class PhotoOptions:
    """Structure-from-motion settings.

    Attributes:
        max_image_size: longest side of the images SIFT sees (COLMAP's default 3200 is slow here).
        max_features: SIFT features per image.
        single_camera: one shared camera when all photos have the same size.
        camera_model: COLMAP camera model to estimate before undistortion.
    """

    max_image_size: int = 1600
    max_features: int = 8192
    single_camera: bool = True
    camera_model: str = "SIMPLE_RADIAL"

    def validate(self) -> PhotoOptions:
        """These options, checked; raises :class:`AarmvsError` naming the first bad one."""
        if self.max_image_size < 64:
            raise AarmvsError(f"SfM max image size must be at least 64, got {self.max_image_size}")
        if self.max_features < 64:
            raise AarmvsError(f"SfM max features must be at least 64, got {self.max_features}")
        return self


def list_photos(folder: str | Path) -> list[Path]:
    """Image files directly inside ``folder``, sorted by name."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def require_pycolmap(verbose: bool = False):
    """The pycolmap module, or an AarmvsError telling how to install it; COLMAP's log kept to warnings."""
    try:
        import pycolmap
    except ImportError:
        raise AarmvsError(
            "reconstructing a folder of photos needs pycolmap for structure from motion: pip install aarmvs[colmap]"
        ) from None
    if not verbose and hasattr(pycolmap, "logging"):
        pycolmap.logging.minloglevel = 1  # warnings and errors only
    return pycolmap


def _same_size(photos: list[Path]) -> bool:
    return len({image_size(photo) for photo in photos}) == 1


def run_sfm(photo_dir: Path, work_dir: Path, options: PhotoOptions) -> Path:
    """Features, matches and incremental mapping; returns the folder of the largest sparse model."""
    pycolmap = require_pycolmap()
    photos = list_photos(photo_dir)
    if len(photos) < 2:
        raise AarmvsError(f"{photo_dir}: structure from motion needs at least two photos, found {len(photos)}")
    work_dir.mkdir(parents=True, exist_ok=True)
    database = work_dir / "database.db"
    if database.exists():
        database.unlink()
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.max_image_size = options.max_image_size
    extraction.sift.max_num_features = options.max_features
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = options.camera_model
    single = options.single_camera and _same_size(photos)
    mode = pycolmap.CameraMode.SINGLE if single else pycolmap.CameraMode.AUTO
    pycolmap.extract_features(database, photo_dir, image_names=[p.name for p in photos], camera_mode=mode,
                              reader_options=reader, extraction_options=extraction, device=pycolmap.Device.cpu)
    pycolmap.match_exhaustive(database, device=pycolmap.Device.cpu)
    sparse_root = work_dir / "sparse"
    if sparse_root.exists():
        shutil.rmtree(sparse_root)
    sparse_root.mkdir(parents=True)
    models = pycolmap.incremental_mapping(database, photo_dir, sparse_root)
    if not models:
        raise AarmvsError(
            f"{photo_dir}: structure from motion registered no images; the photos need more overlap and texture"
        )
    best_index, best = max(models.items(), key=lambda item: item[1].num_reg_images())
    if best.num_reg_images() < 2:
        raise AarmvsError(f"{photo_dir}: structure from motion registered only {best.num_reg_images()} photo(s)")
    return sparse_root / str(best_index)


def undistort(photo_dir: Path, sparse_dir: Path, dense_dir: Path) -> Path:
    """Pinhole images and cameras (COLMAP layout ``images/`` + ``sparse/``) in ``dense_dir``."""
    pycolmap = require_pycolmap()
    if dense_dir.exists():
        shutil.rmtree(dense_dir)
    pycolmap.undistort_images(dense_dir, sparse_dir, photo_dir, output_type="COLMAP")
    return dense_dir


def photos_to_scene(photo_dir: str | Path, scene_dir: str | Path, options: PhotoOptions | None = None,
                    show_progress: bool = True) -> Path:
    """Runs SfM on the photos and writes an MVSNet-layout scene to ``scene_dir``; returns it."""
    options = (options or PhotoOptions()).validate()
    require_pycolmap()
    photo_dir, scene_dir = Path(photo_dir), Path(scene_dir)
    work_dir = scene_dir.parent / "sfm_work"
    log(f"structure from motion on {len(list_photos(photo_dir))} photos (pycolmap)", show_progress)
    sparse_dir = run_sfm(photo_dir, work_dir, options)
    dense_dir = undistort(photo_dir, sparse_dir, work_dir / "dense")
    scene = load_colmap(dense_dir, ImportOptions().validate())
    write_scene(scene_dir, scene)
    return scene_dir
