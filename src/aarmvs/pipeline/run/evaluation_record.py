"""What made a run's evaluation report, so that a rerun keeps the report when nothing it read changed.

After ``reconstruct`` evaluates, ``evaluation/inputs.json`` records the SHA-256 of every file the
evaluation reads (the fused cloud, the depth maps, the ground truth's files, the reference views' images),
the views' cameras (:func:`camera_digest`), the settings (the precision/recall distance among them),
aarmvs's version, and the SHA-256 of the ``report.json`` it wrote. A rerun whose record would be the
same, and whose report and listed files are still there unaltered, keeps them instead of evaluating
again (the figures and error-coloured PLYs take most of an evaluation's time). Anything else (a missing,
unreadable or altered record or report, either one a symlink or not a regular file, ``--overwrite``)
evaluates again.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Sequence

from aarmvs import __version__
from aarmvs.io.atomic import atomic_write_text
from aarmvs.pipeline.depth.fingerprint import camera_digest, file_digest

_FORMAT = 1
RECORD_NAME = "inputs.json"
REPORT_NAME = "report.json"


def evaluation_inputs(files: Sequence[Path], scene, view_ids: Sequence[int], settings: dict) -> dict:
    """The record of an evaluation that reads ``files`` and the cameras of ``view_ids`` in ``scene``."""
    return {
        "format": _FORMAT,
        "aarmvs_version": __version__,
        "settings": json.loads(json.dumps(settings, default=str)),
        "files": {str(Path(path).resolve()): file_digest(path) for path in sorted(set(files))},
        "cameras": {str(view_id): camera_digest(scene.views[view_id]) for view_id in view_ids},
    }


def kept_report(report_dir: Path, inputs: dict) -> dict | None:
    """The report in ``report_dir`` when its record equals ``inputs`` and it and its files are intact; else None."""
    paths = (report_dir / RECORD_NAME, report_dir / REPORT_NAME)
    if any(path.is_symlink() or not path.is_file() for path in paths):  # never read through a link or a FIFO
        return None
    try:
        record = json.loads(paths[0].read_text())
        text = paths[1].read_bytes()
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return None
    if not isinstance(record, dict) or record.get("inputs") != inputs:
        return None
    if record.get("report_sha256") != hashlib.sha256(text).hexdigest():
        return None
    try:
        report = json.loads(text)
    except (UnicodeDecodeError, json.JSONDecodeError):
        return None
    listed = report.get("files", []) if isinstance(report, dict) else None
    if not isinstance(listed, list) or not all(isinstance(name, str) and (report_dir / name).is_file()
                                               for name in listed):
        return None
    return report if _summary_numbers_readable(report) else None


def _summary_numbers_readable(report: dict) -> bool:
    """Whether the numbers a run prints from its report (:func:`describe_evaluation`) are numbers."""
    parts = [(report.get("point_cloud"), "metrics", ("precision", "recall", "fscore", "threshold", "voxel_size")),
             (report.get("depth"), "scene", ("median_abs_error", "completeness"))]
    for section, key, names in parts:
        if section is None:
            continue
        values = section.get(key, {}) if isinstance(section, dict) else None
        if not isinstance(values, dict):
            return False
        if any(name in values and not isinstance(values[name], (int, float, type(None))) for name in names):
            return False
    return True


def record_report(report_dir: Path, inputs: dict) -> None:
    """Writes ``report_dir``'s record: ``inputs`` and the SHA-256 of the report just written there."""
    digest = hashlib.sha256((report_dir / REPORT_NAME).read_bytes()).hexdigest()
    atomic_write_text(report_dir / RECORD_NAME, json.dumps({"inputs": inputs, "report_sha256": digest}, indent=1) + "\n")
