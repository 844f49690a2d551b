"""``settings.json`` and the results of other settings (``previous/<key>/``).

When the saved depth settings differ from the current ones, the results of the old settings move to
``previous/<key>/`` (not deleted) and stay there until each of their views is finished with the new
ones; a rerun with the old settings brings them back. Which finished views are kept is decided by
their fingerprints (:mod:`aarmvs.pipeline.depth.fingerprint`).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from pathlib import Path
from typing import Sequence

from aarmvs.files import refuse_symlink
from aarmvs.io.atomic import atomic_folder, atomic_write_text, visible_files
from aarmvs.io.layout import RESULT_ENTRIES, OutputLayout
from aarmvs.io.scene import Scene
from aarmvs.pipeline.depth.options import DepthOptions
from aarmvs.pipeline.depth.outputs import write_pairs_for
from aarmvs.progress import log


def load_settings(path: Path) -> dict | None:
    """The saved settings, or None when absent or unreadable (then nothing is resumed)."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def save_settings(path: Path, settings: dict) -> None:
    """Writes settings as indented JSON, atomically."""
    atomic_write_text(path, json.dumps(settings, indent=2, sort_keys=True) + "\n")


def can_resume(outputs: OutputLayout, options: DepthOptions) -> bool:
    """True when the saved depth settings equal the current ones (finished views may be kept)."""
    saved = load_settings(outputs.settings)
    return saved is not None and saved.get("depth") == options.fingerprint()


def settings_key(settings: dict | None) -> str:
    """A short name for a set of depth settings (the folder name under ``previous/``)."""
    if not settings or "depth" not in settings:
        return "unknown"
    text = json.dumps(settings["depth"], sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def has_depth_maps(outputs: OutputLayout) -> bool:
    return any(visible_files(outputs.depth_dir, "*.pfm")) if outputs.depth_dir.is_dir() else False


def move_entries(source: Path, target: Path) -> None:
    """Moves the result entries present in ``source`` into ``target`` (each one a rename)."""
    target.mkdir(parents=True, exist_ok=True)
    for name in RESULT_ENTRIES:
        if (source / name).exists():
            os.replace(source / name, target / name)


def remove_entry(path: Path) -> None:
    """Removes a file or folder if present."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def set_aside_results(outputs: OutputLayout, new_settings: dict, show_progress: bool = True) -> None:
    """Settings changed: moves the finished results of the old ones to ``previous/<key>/`` instead of
    deleting them, and brings back results of the new settings kept there by an earlier run."""
    root = outputs.root
    refuse_symlink(outputs.previous)  # results are moved there: never into a linked folder elsewhere
    if has_depth_maps(outputs):
        key = settings_key(load_settings(outputs.settings))
        log(f"{root}: settings changed; the results of the earlier settings are kept in "
            f"{outputs.previous / key} until this run has finished", show_progress)
        with atomic_folder(outputs.previous / key) as staging:
            move_entries(root, staging)
    kept = outputs.previous / settings_key(new_settings)
    if kept.is_dir():
        log(f"{root}: resuming the results of these settings from {kept}", show_progress)
        for name in RESULT_ENTRIES:
            if (kept / name).exists():
                remove_entry(root / name)
        move_entries(kept, root)
        shutil.rmtree(kept)


def discard_earlier_results(outputs: OutputLayout, ids: Sequence[int], show_progress: bool = True) -> None:
    """Drops the results of earlier settings kept in ``previous/<key>/`` once each of their views is finished
    with the new settings; a set holding views outside ``ids`` (a run on a subset) is kept."""
    previous = outputs.previous
    if not previous.is_dir() or not all(outputs.is_finished(view_id) for view_id in ids):
        return
    for kept in sorted(path for path in previous.iterdir() if path.is_dir() and not path.is_symlink()):
        depth_dir = OutputLayout(kept).depth_dir
        views = {int(path.stem) for path in visible_files(depth_dir, "*.pfm") if path.stem.isdigit()}
        others = sorted(views - set(ids))
        if others:
            log(f"{kept}: kept, it holds the results of views {others} that this run did not compute", show_progress)
            continue
        log(f"{outputs.root}: all {len(ids)} views done; removing the results of earlier settings in {kept}",
            show_progress)
        shutil.rmtree(kept)
    if not any(previous.iterdir()):
        previous.rmdir()


def refresh_output(outputs: OutputLayout, scene: Scene, options: DepthOptions, settings: dict,
                   show_progress: bool = True) -> None:
    """Before computing (holding the output lock): sets aside results of other settings, saves
    ``settings`` and the pair list."""
    if not can_resume(outputs, options):
        set_aside_results(outputs, {"depth": options.fingerprint()}, show_progress)
    save_settings(outputs.settings, settings)
    write_pairs_for(outputs, scene)
