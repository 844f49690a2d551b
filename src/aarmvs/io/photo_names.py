"""The user's photo names of a scene's views (``sfm.json`` of structure from motion) and how they are shown.

Files on disk keep the view numbers (``images/00000003.png``, ``depth/00000003.pfm``: formats and
tools expect them); what people read (the report, the viewer, summaries, logs) names the photo, with
the view number beside it where both matter.
"""

from __future__ import annotations

import json
from pathlib import Path

from aarmvs.errors import file_error
from aarmvs.io.layout import OutputLayout

SFM_FILE = "sfm.json"


def photo_names(root: str | Path) -> dict[int, str]:
    """``{view id: photo name}`` from ``root/sfm.json`` (an SfM scene) or ``root/sfm_scene/sfm.json``
    (a reconstruction of photos); empty for other folders."""
    root = Path(root)
    for path in (root / SFM_FILE, OutputLayout(root).sfm_scene / SFM_FILE):
        if path.is_file():
            return _read_names(path)
    return {}


def _read_names(path: Path) -> dict[int, str]:
    try:
        record = json.loads(path.read_text())
        rows = record["views"]
        names = {int(row[0]): str(row[1]) for row in rows}
    except (OSError, UnicodeDecodeError, ValueError, KeyError, TypeError, IndexError):
        raise file_error(path, "not a readable sfm.json (views: [id, photo, ...] rows)") from None
    return names


def view_label(view_id: int, names: dict[int, str]) -> str:
    """``000010.png (view 3)`` where the photo is known, else ``view 3``."""
    return f"{names[view_id]} (view {view_id})" if view_id in names else f"view {view_id}"


def mapping_line(names: dict[int, str], where: str, suffix: str = "") -> str:
    """One line: which photo each view's file (``00000003`` + ``suffix``) stands for, the middle elided."""
    pairs = [f"{view:08d}{suffix} = {names[view]}" for view in sorted(names)]
    shown = pairs if len(pairs) <= 4 else pairs[:3] + ["...", pairs[-1]]
    return f"files by photo: {', '.join(shown)} (all in {where})"
