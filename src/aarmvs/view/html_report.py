"""``OUT/index.html``: a static page of a run, written by ``reconstruct`` and ``evaluate``.

It shows what is in the folder, with links relative to it (so the folder can be moved or shared):
the closing lines of the run (what to open with what), the settings, counts and timings
(``settings.json``, ``summary.json``), the evaluation's numbers and figures (``evaluation/``), and
every view's image, depth and confidence previews and filtering mask.
"""

from __future__ import annotations

import html
import json
import os
from pathlib import Path
from typing import Any

from typing_extensions import TypedDict  # pydantic needs this one before Python 3.12

from aarmvs.io.atomic import atomic_write_text
from aarmvs.io.decode import decode, not_an_object, read_document
from aarmvs.io.layout import (
    CONFIDENCE_PREVIEW_DIR, DEPTH_PREVIEW_DIR, FUSED_CLOUD, IMAGES_DIR, INDEX_PAGE, MASKS_DIR, REPORT_FILE,
    SETTINGS_FILE, SUMMARY_FILE, OutputLayout,
)
from aarmvs.io.photo_names import photo_names, view_label

INDEX = INDEX_PAGE
PREVIEW_FOLDERS = (("image", IMAGES_DIR), ("depth", DEPTH_PREVIEW_DIR), ("confidence", CONFIDENCE_PREVIEW_DIR),
                   ("kept by filtering", MASKS_DIR))
STYLE = """
body { font-family: system-ui, sans-serif; margin: 1.5em auto; max-width: 1200px; color: #222; }
h1 { font-size: 1.4em; } h2 { font-size: 1.15em; margin-top: 1.6em; border-bottom: 1px solid #ccc; }
code, pre { background: #f4f4f4; padding: 0.1em 0.3em; } pre { padding: 0.6em; overflow-x: auto; }
table { border-collapse: collapse; } td, th { padding: 0.25em 0.7em; vertical-align: top; border-bottom: 1px solid #eee; text-align: left; }
.views img { width: 220px; image-rendering: pixelated; } .figures img { max-width: 100%; margin: 0.4em 0; }
"""


class RunSummary(TypedDict, total=False):
    """The part of ``summary.json`` the page shows (other keys are kept but not read)."""

    views: int
    computed: int
    resumed: int
    points: int
    seconds: dict[str, float]


class CloudMetrics(TypedDict, total=False):
    precision: float
    recall: float
    fscore: float
    threshold: float


class CloudSection(TypedDict, total=False):
    metrics: CloudMetrics


class DepthSection(TypedDict, total=False):
    scene: dict[str, Any]


class EvaluationRecord(TypedDict, total=False):
    """The part of ``evaluation/report.json`` the page shows."""

    point_cloud: CloudSection
    depth: DepthSection


def read_record(path: Path, record: type) -> dict | None:
    """The JSON object at ``path`` checked as ``record`` (a TypedDict), or None when there is no file;
    a malformed file raises :class:`~aarmvs.errors.AarmvsError` naming it and the bad field."""
    if not path.is_file():
        return None
    value = read_document(path, path.name, finite=False)
    if not isinstance(value, dict):
        raise not_an_object(path, path.name, value)
    decode(value, record, path)
    return value


def check_page_inputs(folder: Path) -> None:
    """Reads the run's files the page shows, so that a malformed one stops a command before it writes."""
    layout = OutputLayout(folder)
    read_record(layout.summary, RunSummary)
    read_record(layout.settings, dict[str, Any])


def viewer_command(folder: Path) -> str:
    return f"aarmvs view {folder}"


def closing_lines(folder: Path) -> list[str]:
    """What to open, and with what (printed at the end of ``reconstruct`` and shown on the page)."""
    lines = [f"open the report in a browser: {folder / INDEX}",
             f"look around in 3-D: {viewer_command(folder)}  (then open the URL it prints)"]
    cloud = OutputLayout(folder).fused_cloud
    if cloud.is_file():
        lines += [f"MeshLab, CloudCompare and Open3D open {cloud}",
                  f"mesh it: aarmvs mesh {folder} -o mesh.ply; hand it to COLMAP or OpenMVS: "
                  f"aarmvs export {folder} --format colmap -o WORKSPACE"]
    return lines


def _link(target: Path, folder: Path, text: str | None = None) -> str:
    relative = os.path.relpath(target, folder)
    return f'<a href="{html.escape(relative)}">{html.escape(text or relative)}</a>'


def _image(target: Path, folder: Path, alt: str) -> str:
    relative = html.escape(os.path.relpath(target, folder))
    return f'<a href="{relative}"><img src="{relative}" alt="{html.escape(alt)}" loading="lazy"></a>'


def _table(rows: list[tuple[str, str]]) -> str:
    body = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(v)}</td></tr>" for k, v in rows)
    return f"<table>{body}</table>"


def _summary_section(summary: dict | None) -> str:
    if not summary:
        return ""
    rows = [("views", f"{summary.get('views')} ({summary.get('computed')} computed, {summary.get('resumed')} resumed)"),
            ("points", f"{summary.get('points', 0):,}")]
    rows += [(f"time: {stage}", f"{seconds:.1f} s") for stage, seconds in summary.get("seconds", {}).items()]
    return "<h2>Run</h2>" + _table(rows)


def _evaluation_section(folder: Path, evaluation_dir: Path) -> str:
    report = read_record(evaluation_dir / REPORT_FILE, EvaluationRecord)
    if report is None:
        return ""
    rows = []
    cloud = report.get("point_cloud", {}).get("metrics", {})
    for key in ("precision", "recall", "fscore"):
        if key in cloud:
            rows.append((f"point cloud {key}", f"{100 * cloud[key]:.2f} % at {cloud.get('threshold', float('nan')):.4g}"))
    for key, value in report.get("depth", {}).get("scene", {}).items():
        if isinstance(value, (int, float)):
            rows.append((f"depth maps: {key.replace('_', ' ')}", f"{value:,}" if isinstance(value, int) else f"{value:.4g}"))
    figures = "".join(_image(path, folder, path.stem) for path in sorted((evaluation_dir / "plots").glob("*.png")))
    files = ", ".join(_link(path, folder) for path in sorted(evaluation_dir.glob("*")) if path.is_file())
    return (f"<h2>Evaluation</h2>{_table(rows)}<p>files: {files}</p>"
            f'<div class="figures">{figures}</div>')


def _views_section(folder: Path) -> str:
    names = sorted(path.stem for path in OutputLayout(folder).depth_preview_dir.glob("*.png"))
    if not names:
        return ""
    header = "".join(f"<th>{label}</th>" for label, _ in PREVIEW_FOLDERS)
    photos = photo_names(folder)
    rows = []
    for name in names:
        shown = view_label(int(name), photos) if name.isdigit() and photos else name  # the photo, where known
        cells = []
        for label, subfolder in PREVIEW_FOLDERS:
            path = folder / subfolder / f"{name}.png"
            cells.append(f"<td>{_image(path, folder, f'{label} {shown}') if path.is_file() else ''}</td>")
        rows.append(f"<tr><th>{html.escape(shown)}</th>{''.join(cells)}</tr>")
    return f'<h2>Views</h2><table class="views"><tr><th>view</th>{header}</tr>{"".join(rows)}</table>'


def _settings_section(settings: dict | None) -> str:
    if settings is None:
        return ""
    return f"<h2>Settings</h2><pre>{html.escape(json.dumps(settings, indent=2))}</pre>"


def render_index(folder: Path, evaluation_dir: Path | None = None) -> str:
    """The page's HTML."""
    layout = OutputLayout(folder)
    evaluation_dir = evaluation_dir or layout.evaluation
    opens = "".join(f"<li>{html.escape(line)}</li>" for line in closing_lines(folder))
    links = " · ".join(_link(folder / name, folder) for name in (FUSED_CLOUD, SETTINGS_FILE, SUMMARY_FILE)
                       if (folder / name).is_file())
    parts = [
        f"<!doctype html><html><head><meta charset='utf-8'><title>aarmvs: {html.escape(folder.name)}</title>"
        f"<style>{STYLE}</style></head><body>",
        f"<h1>aarmvs reconstruction: {html.escape(str(folder))}</h1>",
        f"<p>Interactive 3-D view of the cloud and cameras: run <code>{html.escape(viewer_command(folder))}</code> "
        "and open the address it prints (by default <a href='http://127.0.0.1:8080'>http://127.0.0.1:8080</a>).</p>",
        f"<ul>{opens}</ul><p>{links}</p>",
        _summary_section(read_record(layout.summary, RunSummary)),
        _views_section(folder),
        _evaluation_section(folder, evaluation_dir),
        _settings_section(read_record(layout.settings, dict[str, Any])),
        "</body></html>\n",
    ]
    return "\n".join(part for part in parts if part)


def write_index(folder: str | Path, evaluation_dir: str | Path | None = None) -> Path:
    """Writes ``folder/index.html`` atomically; returns its path."""
    folder = Path(folder)
    path = OutputLayout(folder).index_page
    atomic_write_text(path, render_index(folder, Path(evaluation_dir) if evaluation_dir else None))
    return path
