"""What made a finished depth map, so that a rerun resumes a view only when nothing it depends on changed.

Each finished view records ``fingerprints/%08d.json`` (written after its two PFMs): the depth settings
(:meth:`DepthOptions.fingerprint`), the SHA-256 of the weights file, and for the reference and each of its
source views (in pair.txt's order) the SHA-256 of the image file and of the camera (intrinsics, pose,
image size, depth range). A rerun keeps a view only when its record equals the one it would write now and
its maps are valid (readable, finite, the depth positive and within the sweep's range, the confidence in
``[0, 1]``: a byte-swapped or NaN map is recomputed); otherwise it is recomputed, and the run says why.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Sequence

import numpy as np

from aarmvs.errors import AarmvsError
from aarmvs.io.atomic import atomic_write_text
from aarmvs.io.layout import OutputLayout
from aarmvs.io.pfm import read_pfm

_FORMAT = 1
#: Reasons a finished view is computed again, in the order they are tested.
NOT_FINISHED = "not computed yet"
OVERWRITE = "--overwrite"
_DIGESTS: dict[tuple, str] = {}


def file_digest(path: str | Path) -> str:
    """SHA-256 of a file's bytes (remembered per path, size and modification time within the process)."""
    path = Path(path)
    status = path.stat()
    key = (str(path.resolve()), status.st_size, status.st_mtime_ns)
    if key not in _DIGESTS:
        digest = hashlib.sha256()
        with open(path, "rb") as handle:
            for block in iter(lambda: handle.read(1 << 20), b""):
                digest.update(block)
        _DIGESTS[key] = digest.hexdigest()
    return _DIGESTS[key]


def camera_digest(view) -> str:
    """SHA-256 of what the network and the sweep take from a view's camera (its exact float values)."""
    camera = view.camera
    numbers = [*np.asarray(camera.K, dtype=np.float64).ravel(), *np.asarray(camera.R, dtype=np.float64).ravel(),
               *np.asarray(camera.t, dtype=np.float64).ravel(), camera.width, camera.height, view.depth_min,
               view.depth_interval, view.num_depth, view.depth_max]
    return hashlib.sha256(json.dumps([None if n is None else float(n).hex() for n in numbers]).encode()).hexdigest()


def weights_digest(spec: str) -> str:
    """SHA-256 of the weights file behind ``spec`` (a released name, a file, a checkpoint folder)."""
    from aarmvs.model.weights import weights_file

    return file_digest(weights_file(spec))


def view_fingerprint(scene, view_ids: Sequence[int], settings: dict, weights: str) -> dict:
    """The record of one reference view computed from ``view_ids`` (the reference first)."""
    return {"format": _FORMAT, "depth": settings, "weights": weights,
            "views": [[view_id, file_digest(scene.views[view_id].image_path), camera_digest(scene.views[view_id])]
                      for view_id in view_ids]}


def write_fingerprint(outputs: OutputLayout, view_id: int, record: dict) -> None:
    atomic_write_text(outputs.fingerprint(view_id), json.dumps(record, sort_keys=True) + "\n")


def read_fingerprint(outputs: OutputLayout, view_id: int) -> dict | None:
    """The recorded fingerprint, or None when absent or unreadable."""
    try:
        record = json.loads(outputs.fingerprint(view_id).read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return None
    return record if isinstance(record, dict) else None


def difference(saved: dict | None, expected: dict) -> str | None:
    """Why ``saved`` does not match ``expected`` (None when it does)."""
    if saved is None or saved.get("format") != expected["format"]:
        return "no record of what made it"
    if saved.get("depth") != expected["depth"]:
        return "depth settings changed"
    if saved.get("weights") != expected["weights"]:
        return "weights changed"
    views = saved.get("views")
    if not isinstance(views, list) or [v[0] for v in views if isinstance(v, list) and v] != \
            [v[0] for v in expected["views"]]:
        return "source views changed (pair.txt)"
    if [v[1:2] for v in views] != [v[1:2] for v in expected["views"]]:
        return "images changed"
    if views != expected["views"]:
        return "cameras changed"
    return None


def map_problem(depth_path: Path, confidence_path: Path, low: float, high: float) -> str | None:
    """Why the finished maps cannot be used (None when they can): unreadable, shapes differ, not finite,
    depth outside ``(low, high)`` (a byte-swapped map lands far outside), confidence outside ``[0, 1]``."""
    try:
        depth, confidence = read_pfm(depth_path), read_pfm(confidence_path)
    except AarmvsError as error:
        return f"unreadable map ({str(error).split(': ', 1)[-1]})"
    if depth.ndim != 2 or depth.shape != confidence.shape:
        return "depth and confidence maps of different shapes"
    if not (np.isfinite(depth).all() and np.isfinite(confidence).all()):
        return "map holds NaN or infinite values"
    if not ((depth > low) & (depth < high)).all():
        return "depth outside the sweep's range (negative, zero or byte-swapped values)"
    if not ((confidence >= 0) & (confidence <= 1)).all():
        return "confidence outside [0, 1]"
    return None


@dataclass(frozen=True)
class ResumeCheck:
    """Which views of an output may be resumed: ``stale`` maps each view to compute to the reason."""

    stale: dict[int, str]
    records: dict[int, dict]

    def recomputed(self) -> dict[str, int]:
        """How many finished views are computed again, per reason."""
        counts: dict[str, int] = {}
        for reason in self.stale.values():
            if reason != NOT_FINISHED:
                counts[reason] = counts.get(reason, 0) + 1
        return counts

    def describe(self) -> str | None:
        """``recomputing 2 finished views: weights changed (2)`` (None when none is)."""
        counts = self.recomputed()
        if not counts:
            return None
        total = sum(counts.values())
        reasons = ", ".join(f"{reason} ({count})" for reason, count in counts.items())
        return f"recomputing {total} finished view{'s' * (total != 1)}: {reasons}"

    def only(self, ids: Sequence[int]) -> ResumeCheck:
        """The check of ``ids`` alone (a rank's share of the views)."""
        return ResumeCheck({v: self.stale[v] for v in ids if v in self.stale}, {v: self.records[v] for v in ids})


def check_resume(outputs: OutputLayout, scene, ids: Sequence[int], sets: dict[int, list[int]], hypotheses: dict[int, np.ndarray],
                 options, resume: bool = True) -> ResumeCheck:
    """The fingerprints of ``ids`` (their view ``sets`` and depth ``hypotheses``) and the views to compute."""
    settings, weights = options.fingerprint(), weights_digest(options.weights)
    records = {v: view_fingerprint(scene, sets[v], settings, weights) for v in ids}
    stale = {}
    for view_id in ids:
        if not outputs.depth(view_id).is_file() or not outputs.confidence(view_id).is_file():
            stale[view_id] = NOT_FINISHED
        elif not resume:
            stale[view_id] = OVERWRITE
        else:
            values = np.asarray(hypotheses[view_id], dtype=np.float64)
            step = float(np.abs(np.diff(values)).max()) if len(values) > 1 else float(values[0])
            low, high = max(float(values.min()) - step, 0.0), float(values.max()) + step
            reason = difference(read_fingerprint(outputs, view_id), records[view_id]) or \
                map_problem(outputs.depth(view_id), outputs.confidence(view_id), low, high)
            if reason is not None:
                stale[view_id] = reason
    return ResumeCheck(stale, records)
