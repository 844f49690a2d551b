"""Importing a scene: detect its format, load it with that format's importer, write the MVSNet layout."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np

from aarmvs.errors import file_error
from aarmvs.io.atomic import atomic_folder, atomic_write_text
from aarmvs.io.manifest import check_output_folder, write_manifest
from aarmvs.io.importers.colmap import find_model_folder, load_colmap
from aarmvs.io.importers.idr import find_camera_file, load_idr, object_sphere
from aarmvs.io.importers.middlebury import find_par_file, load_middlebury
from aarmvs.io.importers.options import ImportOptions
from aarmvs.io.images import write_image
from aarmvs.io.masks import mask_image, read_mask, require_mask
from aarmvs.io.scene import Scene, read_scene, write_scene

FORMATS = ("idr", "middlebury", "colmap")


def detect_format(src: str | Path) -> str:
    """The format of ``src`` (``idr``, ``middlebury`` or ``colmap``); raises when none fits."""
    src = Path(src)
    if not src.exists():
        raise file_error(src, "does not exist")
    if find_camera_file(src) is not None:
        return "idr"
    if find_par_file(src) is not None:
        return "middlebury"
    if src.is_dir() and find_model_folder(src) is not None:
        return "colmap"
    raise file_error(
        src,
        "unknown scene format: expected an IDR/NeuS cameras_sphere.npz, a Middlebury *_par.txt, "
        "or a COLMAP model (cameras/images/points3D .txt or .bin); pass --format if detection fails",
    )


def load_source(src: str | Path, options: ImportOptions | None = None) -> Scene:
    """The scene at ``src`` as a :class:`Scene` (images still at the source)."""
    src = Path(src)
    options = (options or ImportOptions()).validate()
    if not src.exists():
        raise file_error(src, "does not exist")
    return _load(src, options, detect_format(src) if options.format == "auto" else options.format)


def _load(src: Path, options: ImportOptions, fmt: str) -> Scene:
    """The format's loader on validated options."""
    loaders = {"idr": load_idr, "middlebury": load_middlebury, "colmap": load_colmap}
    return loaders[fmt](src, replace(options, format=fmt))


def import_scene(src: str | Path, out: str | Path, options: ImportOptions | None = None) -> Scene:
    """Imports ``src`` into an MVSNet-layout folder ``out``; returns the written scene, read back."""
    options = (options or ImportOptions()).validate()
    src, out = Path(src), Path(out)
    check_output_folder(out, "scene", inputs=[src, src.parent if src.is_file() else None], overwrite=options.overwrite,
                        replaced_whole=True)
    fmt = detect_format(src) if options.format == "auto" else options.format
    scene = _load(src, options, fmt)
    # Written into a staging folder that replaces ``out`` only when complete: a failed import leaves
    # nothing behind, and --overwrite removes the old scene (its gt/ too) only once the new one is there.
    with atomic_folder(out) as staging:
        write_manifest(staging, "scene")
        write_scene(staging, scene)
        masks = import_masks(scene, staging)
        record = {
            "source": str(src.resolve()),
            "format": fmt,
            "options": {key: (str(value) if isinstance(value, Path) else value) for key, value in vars(options).items()},
            "views": {str(view_id): str(scene.views[view_id].image_path) for view_id in scene.view_ids},
            "masks": {str(view_id): str(path) for view_id, path in masks.items()},
        }
        atomic_write_text(staging / "import.json", json.dumps(record, indent=2) + "\n")
        sphere = object_sphere(src) if fmt == "idr" else None
        if sphere is not None:  # the region `reconstruct --roi auto` keeps (read by aarmvs.pipeline.fusion.roi)
            centre, radius = sphere
            box = {"center": centre.tolist(), "axes": np.eye(3).tolist(), "half_size": [radius] * 3,
                   "source": "the IDR scale_mat's bounding sphere"}
            atomic_write_text(staging / "roi.json", json.dumps(box, indent=2) + "\n")
    return read_scene(out)


MASK_FOLDERS = ("mask", "masks")


def source_masks(scene: Scene) -> dict[int, Path]:
    """Per view, its mask in a ``mask/`` or ``masks/`` folder beside its image folder ({} when none).

    Masks match images as :func:`aarmvs.io.masks.find_mask` says (``010.png`` for ``000010.png``).
    """
    image_dir = scene.views[scene.view_ids[0]].image_path.parent
    folder = next((image_dir.parent / name for name in MASK_FOLDERS if (image_dir.parent / name).is_dir()), None)
    if folder is None or folder == image_dir:
        return {}
    return {view_id: require_mask(folder, scene.views[view_id].image_path.name) for view_id in scene.view_ids}


def import_masks(scene: Scene, out: Path) -> dict[int, Path]:
    """Writes the source's masks as ``out/masks/%08d.png`` (0/255); returns the source mask of each view."""
    masks = source_masks(scene)
    for view_id, path in masks.items():
        keep = read_mask(path, scene.views[view_id].camera.size)
        write_image(out / "masks" / f"{view_id:08d}.png", mask_image(keep))
    return masks
