"""Importers: calibrated scenes in other layouts to the MVSNet layout read by :func:`read_scene`.

``import_scene(src, out, options)`` detects (or is told) the format, builds a :class:`Scene`
whose views point at the source images (view ids 0..N-1 in the source's image order), writes it
with :func:`write_scene`, and records the source, the options and each view's source image in
``out/import.json``. The output folder must be empty or absent, unless ``overwrite`` replaces it
(only after the new scene is complete).

Formats: ``idr`` (IDR/NeuS ``cameras_sphere.npz``), ``middlebury`` (``*_par.txt``), ``colmap``
(sparse model, text or binary). Depth ranges and view selection: see :mod:`.common`.
"""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

from aarmvs.errors import file_error
from aarmvs.io.atomic import atomic_folder, atomic_write_text
from aarmvs.io.importers.common import ImportOptions
from aarmvs.io.scene import Scene, read_scene, write_scene

FORMATS = ("idr", "middlebury", "colmap")


def detect_format(src: str | Path) -> str:
    """The format of ``src`` (``idr``, ``middlebury`` or ``colmap``); raises when none fits."""
    from aarmvs.io.importers.colmap import find_model_folder
    from aarmvs.io.importers.idr import find_camera_file
    from aarmvs.io.importers.middlebury import find_par_file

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
    from aarmvs.io.importers.colmap import load_colmap
    from aarmvs.io.importers.idr import load_idr
    from aarmvs.io.importers.middlebury import load_middlebury

    src = Path(src)
    options = (options or ImportOptions()).validate()
    if not src.exists():
        raise file_error(src, "does not exist")
    fmt = detect_format(src) if options.format == "auto" else options.format
    loaders = {"idr": load_idr, "middlebury": load_middlebury, "colmap": load_colmap}
    return loaders[fmt](src, options)


def import_scene(src: str | Path, out: str | Path, options: ImportOptions | None = None) -> Scene:
    """Imports ``src`` into an MVSNet-layout folder ``out``; returns the written scene, read back."""
    options = (options or ImportOptions()).validate()
    src, out = Path(src), Path(out)
    if out.exists() and src.exists() and out.resolve() == (src if src.is_dir() else src.parent).resolve():
        raise file_error(out, "the output folder must differ from the source folder")
    if out.exists() and not out.is_dir():
        raise file_error(out, "the output path is a file, not a folder")
    if out.is_dir() and any(out.iterdir()) and not options.overwrite:
        raise file_error(out, "the output folder is not empty; pass --overwrite to replace it")
    fmt = detect_format(src) if options.format == "auto" else options.format
    scene = load_source(src, _with_format(options, fmt))
    record = {
        "source": str(src.resolve()),
        "format": fmt,
        "options": {key: (str(value) if isinstance(value, Path) else value) for key, value in vars(options).items()},
        "views": {str(view_id): str(scene.views[view_id].image_path) for view_id in scene.view_ids},
    }
    # Written into a staging folder that replaces ``out`` only when complete: a failed import leaves
    # nothing behind, and --overwrite removes the old scene (its gt/ too) only once the new one is there.
    with atomic_folder(out) as staging:
        write_scene(staging, scene)
        atomic_write_text(staging / "import.json", json.dumps(record, indent=2) + "\n")
    return read_scene(out)


def _with_format(options: ImportOptions, fmt: str) -> ImportOptions:
    return replace(options, format=fmt)


__all__ = ["FORMATS", "ImportOptions", "detect_format", "import_scene", "load_source"]
