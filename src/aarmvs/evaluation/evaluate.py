"""Evaluation runs that write reports: JSON, CSV, PNG plots and error-coloured PLY files.

Entry points:

- :func:`evaluate_point_cloud` - a predicted PLY against a ground-truth PLY by the DTU protocol
  (observation mask + plane), the Tanks and Temples protocol (tau, optional alignment and crop) or
  the generic comparison (optional bounding box, thinning, cut-off and F-score threshold);
- :func:`evaluate_depth` - a folder of predicted PFM depth maps against a folder of GT PFMs (+ masks);
- :func:`evaluate_reconstruction` - what the pipeline calls at the end of a run: the depth maps of an
  output folder and, when both sides have one, its fused cloud against the ground-truth cloud.

Each writes into ``report_dir`` (when given): ``report.json`` (settings, inputs, numbers, warnings),
``metrics.csv`` (long format: section, item, metric, value), ``depth_views.csv`` (one row per view),
``plots/*.png`` and ``errors_pred.ply`` / ``errors_gt.ply`` (points coloured by their error,
grey where the error was not used).
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, fields, is_dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from aarmvs import __version__
from aarmvs.errors import AarmvsError, file_error
from aarmvs.evaluation import plots
from aarmvs.evaluation.depth import DepthEvaluation, error_map, evaluate_depth_maps, load_view
from aarmvs.evaluation.dtu import evaluate_dtu, load_observation_mask, load_plane
from aarmvs.evaluation.options import DepthMetricOptions, PointCloudOptions, ReportOptions
from aarmvs.evaluation.pointcloud import (
    accuracy_completeness,
    cumulative_curve,
    fscore_from_distances,
    inside_box,
    thin_points,
    voxel_thin_both,
)
from aarmvs.evaluation.tanks import CropVolume, evaluate_tanks, load_alignment
from aarmvs.io.atomic import atomic_write_text, visible_files
from aarmvs.io.ply import read_ply, write_ply
from aarmvs.io.scene import read_scene
from aarmvs.io.tables import write_csv


# ---------------------------------------------------------------------------------------------
# Point clouds


def evaluate_point_cloud(
    pred_ply: str | Path,
    gt_ply: str | Path,
    options: PointCloudOptions | None = None,
    report_dir: str | Path | None = None,
    report_options: ReportOptions | None = None,
) -> dict:
    """Compares two PLY files; returns (and writes, with ``report_dir``) the report dictionary."""
    options = (options or PointCloudOptions()).validate()
    return _point_cloud_report(pred_ply, gt_ply, options, report_dir, (report_options or ReportOptions()).validate())


def _point_cloud_report(pred_ply: str | Path, gt_ply: str | Path, options: PointCloudOptions,
                        report_dir: str | Path | None, report_options: ReportOptions) -> dict:
    """:func:`evaluate_point_cloud` on validated options."""
    started = time.perf_counter()
    warnings: list[str] = []
    pred = _finite_points(read_ply(pred_ply).points, pred_ply, warnings)
    gt = _finite_points(read_ply(gt_ply).points, gt_ply, warnings)
    section, artefacts = _compare_clouds(pred, gt, options)
    section["inputs"] = {"prediction": str(pred_ply), "ground_truth": str(gt_ply)}
    section["warnings"] = warnings
    section["seconds"] = round(time.perf_counter() - started, 3)
    report = _report_header({"point_cloud": _settings(options)}) | {"point_cloud": section}
    if report_dir is not None:
        _write_point_cloud_outputs(Path(report_dir), artefacts, report_options, report)
        write_report(report_dir, report)
    return report


def _finite_points(points: np.ndarray, path: str | Path, warnings: list[str]) -> np.ndarray:
    """Drops points with non-finite coordinates (noting it); an empty cloud is an error."""
    finite = np.all(np.isfinite(points), axis=1)
    if not finite.all():
        warnings.append(f"{path}: ignored {int((~finite).sum())} point(s) with non-finite coordinates")
        points = points[finite]
    if len(points) == 0:
        raise file_error(path, "the point cloud has no (finite) points")
    return points


@dataclass
class _CloudArtefacts:
    """Arrays behind a point-cloud section, for plots and PLYs."""

    protocol: str
    unit: str
    pred_points: np.ndarray
    pred_distances: np.ndarray
    gt_points: np.ndarray
    gt_distances: np.ndarray
    histogram_max: float
    color_max: float
    threshold: float | None = None
    curve_distances: np.ndarray | None = None
    precision_curve: np.ndarray | None = None
    recall_curve: np.ndarray | None = None
    curve_title: str = ""


def _compare_clouds(pred: np.ndarray, gt: np.ndarray, options: PointCloudOptions) -> tuple[dict, _CloudArtefacts]:
    """Runs the chosen protocol; returns the report section and the arrays for the figures."""
    if options.protocol == "dtu":
        return _compare_dtu(pred, gt, options)
    if options.protocol == "tanks":
        return _compare_tanks(pred, gt, options)
    return _compare_generic(pred, gt, options)


def _compare_dtu(pred, gt, options):
    result = evaluate_dtu(pred, gt, load_observation_mask(options.dtu_mask), load_plane(options.dtu_plane), options.dtu)
    metrics = result.to_dict()
    section = {"protocol": "dtu", "unit": "mm", "metrics": metrics}
    color_max = options.error_color_max or 0.1 * options.dtu.max_distance
    return section, _CloudArtefacts(
        "dtu", "mm", result.pred_points, result.pred_distances, gt, result.gt_distances,
        histogram_max=options.dtu.max_distance, color_max=color_max,
    )


def _compare_tanks(pred, gt, options):
    alignment = load_alignment(options.tanks_align) if options.tanks_align else None
    crop = CropVolume.from_json(options.tanks_crop) if options.tanks_crop else None
    result = evaluate_tanks(pred, gt, options.tanks, alignment, crop)
    metrics = result.to_dict()
    metrics["curves"] = {
        "distance": result.curve_distances.tolist(),
        "precision": result.precision_curve.tolist(),
        "recall": result.recall_curve.tolist(),
    }
    tau = options.tanks.tau
    section = {"protocol": "tanks", "unit": "scene units", "metrics": metrics}
    return section, _CloudArtefacts(
        "tanks", "scene units", result.pred_points, result.pred_distances, result.gt_points, result.gt_distances,
        histogram_max=options.tanks.curve_stretch * tau, color_max=options.error_color_max or tau, threshold=tau,
        curve_distances=result.curve_distances,
        precision_curve=result.precision_curve,
        recall_curve=result.recall_curve,
        curve_title=_scores_title(result.scores),
    )


def _compare_generic(pred, gt, options):
    if options.thin_distance is not None:
        pred = pred[thin_points(pred, options.thin_distance, options.seed)]
    if options.bbox is not None:
        bbox = (np.asarray(options.bbox[:3]), np.asarray(options.bbox[3:]))
        pred, gt = pred[inside_box(pred, *bbox)], gt[inside_box(gt, *bbox)]
    voxel = None
    if options.threshold is not None and options.area_weighting == "voxel":
        voxel = options.voxel_factor * options.threshold
        pred, gt = voxel_thin_both(pred, gt, voxel)
    result = accuracy_completeness(pred, gt, max_dist=options.max_distance)
    metrics = result.to_dict() | {"area_weighting": "voxel" if voxel else "none", "voxel_size": voxel}
    histogram_max = _histogram_top(result.pred_distances, result.gt_distances, options)
    artefacts = _CloudArtefacts(
        "generic", "scene units", pred, result.pred_distances, gt, result.gt_distances,
        histogram_max=histogram_max, color_max=options.error_color_max or options.threshold or histogram_max / 2,
    )
    if options.threshold is not None:
        scores = fscore_from_distances(result.pred_distances, result.gt_distances, options.threshold)
        metrics.update(scores.to_dict())
        artefacts.curve_title = _scores_title(scores) + (f", clouds voxel-thinned at {voxel:g}" if voxel else "")
        distances = options.threshold / 100 * np.arange(1, 501)
        artefacts.threshold = options.threshold
        artefacts.curve_distances = distances
        artefacts.precision_curve = cumulative_curve(result.pred_distances, distances)
        artefacts.recall_curve = cumulative_curve(result.gt_distances, distances)
    return {"protocol": "generic", "unit": "scene units", "metrics": metrics}, artefacts


def _scores_title(scores) -> str:
    return (f"precision {100 * scores.precision:.2f} %, recall {100 * scores.recall:.2f} %, "
            f"F-score {100 * scores.fscore:.2f} % at {scores.threshold:g}")


def _histogram_top(pred_distances: np.ndarray, gt_distances: np.ndarray, options: PointCloudOptions) -> float:
    """A histogram range: the cut-off, 5x the threshold, or the 99th percentile of the distances."""
    if options.threshold is not None:
        return 5.0 * options.threshold
    if options.max_distance is not None:
        return options.max_distance
    finite = np.concatenate([pred_distances, gt_distances])
    finite = finite[np.isfinite(finite)]
    top = float(np.percentile(finite, 99)) if len(finite) else 1.0
    return top if top > 0 else 1.0


def _write_point_cloud_outputs(
    report_dir: Path, artefacts: _CloudArtefacts, options: ReportOptions, report: dict
) -> None:
    written: list[str] = report.setdefault("files", [])
    if options.plots:
        label = f"distance ({artefacts.unit})"
        path = plots.plot_histograms(
            report_dir / "plots" / "distance_histogram.png",
            {
                "accuracy (prediction to GT)": artefacts.pred_distances,
                "completeness (GT to prediction)": artefacts.gt_distances,
            },
            artefacts.histogram_max, label, artefacts.threshold,
            title=f"{artefacts.protocol}: distances used in the means",
        )
        written.append(str(path.relative_to(report_dir)))
        if artefacts.curve_distances is not None:
            path = plots.plot_cumulative(
                report_dir / "plots" / "precision_recall.png", artefacts.curve_distances,
                {"precision": artefacts.precision_curve, "recall": artefacts.recall_curve}, label, artefacts.threshold,
                title=artefacts.curve_title,
            )
            written.append(str(path.relative_to(report_dir)))
    if options.error_ply:
        for name, points, distances in (
            ("errors_pred.ply", artefacts.pred_points, artefacts.pred_distances),
            ("errors_gt.ply", artefacts.gt_points, artefacts.gt_distances),
        ):
            write_ply(report_dir / name, points, colors=plots.error_colors(distances, artefacts.color_max))
            written.append(name)
        report["point_cloud"]["error_color_max"] = artefacts.color_max


# ---------------------------------------------------------------------------------------------
# Depth maps


def evaluate_depth(
    pred_dir: str | Path,
    gt_dir: str | Path,
    mask_dir: str | Path | None = None,
    options: DepthMetricOptions | None = None,
    report_dir: str | Path | None = None,
    report_options: ReportOptions | None = None,
    scene_root: str | Path | None = None,
) -> dict:
    """Evaluates a folder of depth maps; with ``scene_root`` (cameras) the error PLY is written too."""
    report_options = (report_options or ReportOptions()).validate()
    return _depth_report(pred_dir, gt_dir, mask_dir, options, report_dir, report_options, scene_root)


def _depth_report(pred_dir: str | Path, gt_dir: str | Path, mask_dir: str | Path | None,
                  options: DepthMetricOptions | None, report_dir: str | Path | None, report_options: ReportOptions,
                  scene_root: str | Path | None, views: Sequence[int] | None = None) -> dict:
    """:func:`evaluate_depth` on validated report options (the metric options are checked by
    :func:`evaluate_depth_maps`)."""
    started = time.perf_counter()
    evaluation = evaluate_depth_maps(pred_dir, gt_dir, mask_dir, options, views)
    section = _depth_section(evaluation, pred_dir, gt_dir, mask_dir)
    section["seconds"] = round(time.perf_counter() - started, 3)
    report = _report_header({"depth": evaluation.options.to_dict()}) | {"depth": section}
    if report_dir is not None:
        _write_depth_outputs(Path(report_dir), evaluation, report_options, report, scene_root)
        write_report(report_dir, report)
    return report


def _depth_section(evaluation: DepthEvaluation, pred_dir, gt_dir, mask_dir) -> dict:
    inputs = {"prediction": str(pred_dir), "ground_truth": str(gt_dir), "mask": str(mask_dir) if mask_dir else None}
    section = {"inputs": inputs}
    section.update(evaluation.to_dict())
    warnings = []
    if section["resampled_views"]:
        warnings.append(
            f"{len(section['resampled_views'])} prediction(s) differ in size from the ground truth and were resampled "
            "to it with nearest neighbour (assumes the same field of view)"
        )
    for view in evaluation.views:
        (pw, ph), (gw, gh) = view.pred_size, view.gt_size
        if abs(pw / ph - gw / gh) > 0.01 * (gw / gh):
            warnings.append(
                f"view {view.view.name}: prediction {pw}x{ph} and ground truth {gw}x{gh} differ in aspect ratio: "
                "a prediction of a cropped image is misaligned by the resampling"
            )
    section["warnings"] = warnings
    return section


def _write_depth_outputs(
    report_dir: Path, evaluation: DepthEvaluation, options: ReportOptions, report: dict, scene_root
) -> None:
    written: list[str] = report.setdefault("files", [])
    rows = [view.to_dict() for view in evaluation.views] + [{"view": "scene", **evaluation.scene.to_dict()}]
    write_csv(report_dir / "depth_views.csv", [json_ready(row) for row in rows])
    written.append("depth_views.csv")
    error_top = max(evaluation.options.abs_thresholds)
    if options.plots:
        path = plots.plot_histograms(
            report_dir / "plots" / "depth_error_histogram.png", {"|pred - gt|": evaluation.absolute_errors},
            2.0 * error_top, "absolute depth error", None, title="depth error histogram (all views)",
        )
        written.append(str(path.relative_to(report_dir)))
        for view in evaluation.views[: options.max_view_plots]:
            loaded = load_view(view.view, evaluation.options)
            path = plots.plot_depth_view(
                report_dir / "plots" / f"depth_{view.view.name}.png", loaded.pred, loaded.gt, error_map(loaded),
                f"view {view.view.name}: mean |error| {view.metrics.mean_abs_error:.4g}, "
                f"completeness {view.metrics.completeness:.3f}",
                error_top,
            )
            written.append(str(path.relative_to(report_dir)))
    if options.error_ply and scene_root is not None:
        points, colors = _depth_error_cloud(evaluation, Path(scene_root), error_top)
        if points is not None:
            write_ply(report_dir / "errors_depth.ply", points, colors=colors)
            written.append("errors_depth.ply")
            report["depth"]["error_color_max"] = error_top


def _depth_error_cloud(evaluation: DepthEvaluation, scene_root: Path, color_max: float, max_points: int = 2_000_000):
    """Back-projects every evaluated predicted pixel with the scene's cameras, coloured by its error."""
    scene = read_scene(scene_root)
    pieces, errors = [], []
    for view in evaluation.views:
        view_id = int(view.view.name) if view.view.name.isdigit() else None
        if view_id not in scene.views:
            continue
        loaded = load_view(view.view, evaluation.options)
        camera = scene.views[view_id].camera
        height, width = loaded.gt.shape
        if (camera.width, camera.height) != (width, height):
            camera = camera.resized(width, height, convention="exact")
        error = error_map(loaded)
        evaluated = np.isfinite(error)
        pieces.append(camera.backproject(np.where(evaluated, loaded.pred, 0.0))[evaluated])
        errors.append(error[evaluated])
    if not pieces:
        return None, None
    points, error = np.concatenate(pieces), np.concatenate(errors)
    if len(points) > max_points:
        keep = np.sort(np.random.default_rng(0).choice(len(points), max_points, replace=False))
        points, error = points[keep], error[keep]
    return points, plots.error_colors(error, color_max)


# ---------------------------------------------------------------------------------------------
# The pipeline's entry point


def find_ground_truth(gt_root: str | Path) -> dict[str, Path | None]:
    """Locates GT depth maps, masks, a GT cloud and a scene with cameras under ``gt_root``.

    Accepts a synthetic scene root (``gt/depth``, ``gt/mask``, ``gt/points.ply``, ``cams/``), its ``gt``
    folder, a folder holding ``depth/`` (+ ``mask/``), or a folder of PFMs itself.
    """
    root = Path(gt_root)
    if not root.exists():
        raise file_error(root, "ground truth not found")
    if root.is_file():
        return {"depth": None, "mask": None, "cloud": root, "scene": None}
    base = root / "gt" if (root / "gt").is_dir() else root
    depth = base / "depth" if (base / "depth").is_dir() else (base if visible_files(base, "*.pfm") else None)
    mask = depth.parent / "mask" if depth is not None and (depth.parent / "mask").is_dir() else None
    cloud = base / "points.ply" if (base / "points.ply").is_file() else None
    scene = next((p for p in (root, base.parent, root.parent, root.parent.parent) if (p / "cams").is_dir()), None)
    return {"depth": depth, "mask": mask, "cloud": cloud, "scene": scene}


def evaluate_reconstruction(
    output_dir: str | Path,
    gt_dir: str | Path,
    report_dir: str | Path | None = None,
    depth_options: DepthMetricOptions | None = None,
    cloud_options: PointCloudOptions | None = None,
    report_options: ReportOptions | None = None,
    pred_cloud: str | Path | None = None,
    depth_subdir: str = "depth",
    depth_views: Sequence[int] | None = None,
) -> dict:
    """Evaluates a reconstruction output folder against ground truth (see :func:`find_ground_truth`).

    Depth maps ``output_dir/<depth_subdir>/*.pfm`` are evaluated when the GT has depth maps; the fused
    cloud (``pred_cloud``, or the only ``*.ply`` in ``output_dir``) when the GT has a cloud. At least
    one of the two must be possible (``depth_views``: only these views' depth maps). Returns the combined
    report; writes it with ``report_dir``.
    """
    output_dir = Path(output_dir)
    if not output_dir.is_dir():
        raise file_error(output_dir, "output folder not found")
    depth_options = depth_options or DepthMetricOptions()
    cloud_options = (cloud_options or PointCloudOptions()).validate()
    report_options = (report_options or ReportOptions()).validate()
    truth = find_ground_truth(gt_dir)
    report = _report_header({"depth": depth_options.to_dict(), "point_cloud": _settings(cloud_options)})
    depth_dir = output_dir / depth_subdir
    if truth["depth"] is not None and depth_dir.is_dir():
        part = _depth_report(depth_dir, truth["depth"], truth["mask"], depth_options, report_dir, report_options,
                             truth["scene"] or output_dir, depth_views)
        report["settings"]["depth"] = part["settings"]["depth"]
        report["depth"] = part["depth"]
        report.setdefault("files", []).extend(part.get("files", []))
    cloud = Path(pred_cloud) if pred_cloud is not None else _single_ply(output_dir)
    if truth["cloud"] is not None and cloud is not None:
        part = _point_cloud_report(cloud, truth["cloud"], cloud_options, report_dir, report_options)
        report["point_cloud"] = part["point_cloud"]
        report.setdefault("files", []).extend(part.get("files", []))
    if "depth" not in report and "point_cloud" not in report:
        raise AarmvsError(
            f"{output_dir}: nothing to evaluate against {gt_dir}: needs {depth_subdir}/*.pfm with GT depth maps, "
            "or a fused .ply with a GT cloud"
        )
    if report_dir is not None:
        write_report(report_dir, report)
    return report


def _single_ply(folder: Path) -> Path | None:
    candidates = visible_files(folder, "*.ply")
    if len(candidates) > 1:
        raise file_error(folder, f"several .ply files ({', '.join(p.name for p in candidates)}); name the fused cloud")
    return candidates[0] if candidates else None


# ---------------------------------------------------------------------------------------------
# Writing


def _report_header(settings: dict) -> dict:
    created = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    return {"aarmvs_version": __version__, "created": created, "settings": settings}


def _settings(options: Any) -> dict:
    """An options dataclass as JSON-ready values (paths as strings)."""
    if is_dataclass(options):
        return {f.name: _settings(getattr(options, f.name)) for f in fields(options)} | (
            {"protocol": options.protocol} if isinstance(options, PointCloudOptions) else {}
        )
    if isinstance(options, Path):
        return str(options)
    if isinstance(options, tuple):
        return list(options)
    return options


def json_ready(value: Any) -> Any:
    """Replaces NaN/inf by None and numpy scalars by Python numbers, recursively."""
    if isinstance(value, dict):
        return {str(k): json_ready(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_ready(v) for v in value]
    if isinstance(value, (np.floating, float)):
        value = float(value)
        return value if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def metric_rows(report: dict) -> list[dict]:
    """The numbers of a report in long form: ``section, item, metric, value`` (no curves)."""
    rows: list[dict] = []
    depth = report.get("depth")
    if depth:
        for metric, value in depth["scene"].items():
            rows.append({"section": "depth", "item": "scene", "metric": metric, "value": value})
        for view in depth["views"]:
            for metric, value in view.items():
                if metric != "view":
                    rows.append({"section": "depth", "item": view["view"], "metric": metric, "value": value})
    cloud = report.get("point_cloud")
    if cloud:
        for metric, value in cloud["metrics"].items():
            if not isinstance(value, dict):
                section = f"point_cloud:{cloud['protocol']}"
                rows.append({"section": section, "item": "scene", "metric": metric, "value": value})
    return rows


def write_report(report_dir: str | Path, report: dict) -> Path:
    """Writes ``report.json`` and ``metrics.csv`` into ``report_dir``; returns the JSON path."""
    report_dir = Path(report_dir)
    report.setdefault("files", [])
    for name in ("report.json", "metrics.csv"):
        if name not in report["files"]:
            report["files"].append(name)
    report["files"] = sorted(set(report["files"]))
    write_csv(report_dir / "metrics.csv", [json_ready(row) for row in metric_rows(report)])
    path = report_dir / "report.json"
    atomic_write_text(path, json.dumps(json_ready(report), indent=2) + "\n")
    return path
