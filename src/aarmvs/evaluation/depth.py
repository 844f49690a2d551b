"""Depth-map metrics against ground truth, per view and for a whole scene.

A pixel has ground truth where the GT depth is finite and positive and the optional mask is set; it
has a prediction where the predicted depth is finite and positive (0 or non-finite = no prediction,
as the filtered depth maps store it). Errors are measured on pixels with both:

- ``mean_abs_error`` / ``median_abs_error``: of ``|pred - gt|`` (scene units, mm on DTU);
- ``abs_within[t]``: the share of those pixels with ``|pred - gt| <= t`` (the complement of the
  training log's ``thres<t>mm_error``; DTU: t = 2, 4, 8 mm);
- ``rel_within[r]``: the share with ``|pred - gt| / gt <= r`` (r = 1 %, 2 %);
- ``completeness``: the share of ground-truth pixels that have a prediction.

A prediction at another resolution is resampled to the ground truth's with nearest neighbour on
pixel centres (GT pixel ``x`` takes prediction pixel ``floor((x + 0.5) * W_pred / W_gt)``), and the
result says so. Scene numbers pool all pixels of all views (not a mean of the per-view numbers).
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np

from aarmvs.errors import AarmvsError, file_error
from aarmvs.evaluation.options import DepthMetricOptions
from aarmvs.io.atomic import visible_files
from aarmvs.io.images import IMAGE_SUFFIXES, read_image
from aarmvs.io.masks import channel_max
from aarmvs.io.pfm import read_pfm


@dataclass(frozen=True)
class DepthMetrics:
    """The numbers of one view or of a scene (NaN where no pixel qualifies)."""

    gt_pixels: int
    evaluated_pixels: int
    completeness: float
    mean_abs_error: float
    median_abs_error: float
    rmse: float
    abs_within: dict[float, float]
    rel_within: dict[float, float]

    def to_dict(self) -> dict:
        """Flat, JSON/CSV-ready: ``abs_within_2``, ``rel_within_1pct`` and so on."""
        flat = {
            "gt_pixels": self.gt_pixels,
            "evaluated_pixels": self.evaluated_pixels,
            "completeness": self.completeness,
            "mean_abs_error": self.mean_abs_error,
            "median_abs_error": self.median_abs_error,
            "rmse": self.rmse,
        }
        flat.update({f"abs_within_{_label(t)}": v for t, v in self.abs_within.items()})
        flat.update({f"rel_within_{_label(100 * r)}pct": v for r, v in self.rel_within.items()})
        return flat


def _label(value: float) -> str:
    """``2.0 -> "2"``, ``0.5 -> "0.5"``: a compact number for metric names."""
    return f"{value:g}"


def valid_depth(depth: np.ndarray) -> np.ndarray:
    """Pixels holding a depth: finite and positive."""
    depth = np.asarray(depth)
    with np.errstate(invalid="ignore"):
        return np.isfinite(depth) & (depth > 0)


def resample_nearest(depth: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Resamples an (H, W) map to ``size = (width, height)`` with nearest neighbour on pixel centres (the
    map itself when it has that size already)."""
    width, height = size
    if depth.shape[:2] == (height, width):
        return depth
    rows = np.minimum(((np.arange(height) + 0.5) * depth.shape[0] / height).astype(np.int64), depth.shape[0] - 1)
    cols = np.minimum(((np.arange(width) + 0.5) * depth.shape[1] / width).astype(np.int64), depth.shape[1] - 1)
    return depth[rows[:, None], cols[None, :]]


@dataclass
class _Errors:
    """Per-pixel errors of the evaluated pixels and the count of GT pixels (pooled for scenes)."""

    absolute: np.ndarray
    relative: np.ndarray
    gt_pixels: int

    @staticmethod
    def pooled(parts: list["_Errors"]) -> "_Errors":
        if not parts:
            return _Errors(np.zeros(0, np.float32), np.zeros(0, np.float32), 0)
        return _Errors(
            np.concatenate([p.absolute for p in parts]),
            np.concatenate([p.relative for p in parts]),
            sum(p.gt_pixels for p in parts),
        )

    def metrics(self, options: DepthMetricOptions) -> DepthMetrics:
        count = len(self.absolute)
        absolute = self.absolute.astype(np.float64)
        nan = math.nan

        def share(values: np.ndarray, threshold: float) -> float:
            return float(np.count_nonzero(values <= threshold)) / count if count else nan

        return DepthMetrics(
            gt_pixels=self.gt_pixels,
            evaluated_pixels=count,
            completeness=count / self.gt_pixels if self.gt_pixels else nan,
            mean_abs_error=float(absolute.mean()) if count else nan,
            median_abs_error=float(np.median(absolute)) if count else nan,
            rmse=float(np.sqrt(np.mean(absolute**2))) if count else nan,
            abs_within={t: share(self.absolute, t) for t in options.abs_thresholds},
            rel_within={r: share(self.relative, r) for r in options.rel_thresholds},
        )


def _depth_errors(pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None) -> tuple[_Errors, np.ndarray]:
    """Errors of the evaluated pixels and the full error map (NaN where not evaluated)."""
    pred = np.asarray(pred, dtype=np.float32)
    gt = np.asarray(gt, dtype=np.float32)
    if pred.shape != gt.shape:
        raise AarmvsError(f"prediction {pred.shape} and ground truth {gt.shape} differ in size; resample first")
    has_gt = valid_depth(gt)
    if mask is not None:
        if mask.shape != gt.shape:
            raise AarmvsError(f"mask {mask.shape} and ground truth {gt.shape} differ in size")
        has_gt &= mask.astype(bool)
    evaluated = has_gt & valid_depth(pred)
    error_map = np.full(gt.shape, np.nan, dtype=np.float32)
    absolute = np.abs(pred[evaluated] - gt[evaluated])
    error_map[evaluated] = absolute
    errors = _Errors(absolute, absolute / gt[evaluated], int(np.count_nonzero(has_gt)))
    return errors, error_map


def depth_metrics(
    pred: np.ndarray, gt: np.ndarray, mask: np.ndarray | None = None, options: DepthMetricOptions | None = None
) -> DepthMetrics:
    """Metrics of one predicted depth map against its ground truth (same size; see the module docstring)."""
    options = (options or DepthMetricOptions()).validate()
    errors, _ = _depth_errors(pred, gt, mask)
    return errors.metrics(options)


# ---------------------------------------------------------------------------------------------
# Folders of depth maps


@dataclass(frozen=True)
class DepthView:
    """Where one view's files are: prediction, ground truth and optional mask."""

    name: str
    pred_path: Path
    gt_path: Path
    mask_path: Path | None


@dataclass(frozen=True)
class LoadedView:
    """One view's arrays at the ground truth's resolution."""

    pred: np.ndarray
    gt: np.ndarray
    mask: np.ndarray | None
    pred_size: tuple[int, int]  # (width, height) of the prediction file


@dataclass
class DepthViewResult:
    """Per-view outcome: the metrics and the resampling that was needed."""

    view: DepthView
    metrics: DepthMetrics
    pred_size: tuple[int, int]
    gt_size: tuple[int, int]

    def to_dict(self) -> dict:
        return {
            "view": self.view.name,
            **self.metrics.to_dict(),
            "pred_size": f"{self.pred_size[0]}x{self.pred_size[1]}",
            "gt_size": f"{self.gt_size[0]}x{self.gt_size[1]}",
            "resampled_nearest": self.pred_size != self.gt_size,
        }


@dataclass
class DepthEvaluation:
    """Per-view results, the pooled scene metrics and the pooled absolute errors (for histograms)."""

    views: list[DepthViewResult]
    scene: DepthMetrics
    absolute_errors: np.ndarray = field(repr=False)
    options: DepthMetricOptions

    def to_dict(self) -> dict:
        return {
            "scene": self.scene.to_dict(),
            "views": [view.to_dict() for view in self.views],
            "resampled_views": [v.view.name for v in self.views if v.pred_size != v.gt_size],
        }


def _view_key(path: Path) -> str:
    """Matching key of a file: the integer in its name when it has one (``00000003_depth`` -> "3")."""
    digits = re.search(r"\d+", path.stem)
    return str(int(digits.group())) if digits else path.stem


#: The names the tool writes per view (``00000001.pfm``); they win over other names with the same number.
_OWN_NAME = re.compile(r"\d{8}")


def _index(folder: Path, suffixes: tuple[str, ...]) -> dict[str, Path]:
    """``view key -> file``: a view's own name (``00000001.pfm``) where there is one, else the one file whose
    name holds the view's number; hidden files and temporaries are ignored."""
    files = [p for p in visible_files(folder) if p.suffix.lower() in suffixes]
    own = {_view_key(p): p for p in files if _OWN_NAME.fullmatch(p.stem)}
    index: dict[str, Path] = dict(own)
    for path in files:
        key = _view_key(path)
        if key in own:
            continue
        if key in index:
            raise file_error(path, f"two files match view {key} ({index[key].name} and {path.name})")
        index[key] = path
    return index


def match_depth_views(pred_dir: str | Path, gt_dir: str | Path, mask_dir: str | Path | None = None,
                      views: Sequence[int] | None = None) -> list[DepthView]:
    """Pairs the PFMs of ``pred_dir`` with those of ``gt_dir`` (and masks) by the number in their names.

    Every ground-truth view (of ``views`` when given: a run on some reference views) must have a prediction
    file (a missing one is an error: a view that predicts nothing should still write an all-zero map);
    predictions without ground truth are ignored.
    """
    pred_dir, gt_dir = Path(pred_dir), Path(gt_dir)
    for folder in (pred_dir, gt_dir) + ((Path(mask_dir),) if mask_dir else ()):
        if not folder.is_dir():
            raise file_error(folder, "folder not found")
    preds, gts = _index(pred_dir, (".pfm",)), _index(gt_dir, (".pfm",))
    masks = _index(Path(mask_dir), IMAGE_SUFFIXES) if mask_dir else {}
    if not gts:
        raise file_error(gt_dir, "no ground-truth .pfm depth maps in this folder")
    if views is not None:
        gts = {key: path for key, path in gts.items() if key.isdigit() and int(key) in set(views)}
        if not gts:
            raise file_error(gt_dir, f"no ground-truth depth map of the views {list(views)}")
    missing = [gts[key].name for key in gts if key not in preds]
    if missing:
        raise file_error(pred_dir, f"no predicted depth map for ground-truth view(s) {', '.join(missing[:5])}")
    if mask_dir:
        no_mask = [gts[key].name for key in gts if key not in masks]
        if no_mask:
            raise file_error(mask_dir, f"no mask for ground-truth view(s) {', '.join(no_mask[:5])}")
    keys = sorted(gts, key=lambda k: (not k.isdigit(), int(k) if k.isdigit() else 0, k))
    return [DepthView(gts[k].stem, preds[k], gts[k], masks.get(k)) for k in keys]


def load_view(view: DepthView, options: DepthMetricOptions | None = None) -> LoadedView:
    """Reads one view's files; the prediction is resampled to the GT size when they differ."""
    options = options or DepthMetricOptions()
    pred = _single_channel(read_pfm(view.pred_path), view.pred_path)
    gt = _single_channel(read_pfm(view.gt_path), view.gt_path)
    pred_size = (pred.shape[1], pred.shape[0])
    if pred.shape != gt.shape:
        pred = resample_nearest(pred, (gt.shape[1], gt.shape[0]))
    mask = None
    if view.mask_path is not None:
        image = read_image(view.mask_path)
        mask = channel_max(image) > options.mask_threshold
        if mask.shape != gt.shape:
            raise file_error(
                view.mask_path, f"mask is {mask.shape[1]}x{mask.shape[0]}, ground truth {gt.shape[1]}x{gt.shape[0]}"
            )
    return LoadedView(pred, gt, mask, pred_size)


def _single_channel(depth: np.ndarray, path: Path) -> np.ndarray:
    if depth.ndim != 2:
        raise file_error(path, f"expected a one-channel depth map, got shape {depth.shape}")
    return depth


def error_map(loaded: LoadedView) -> np.ndarray:
    """Absolute error per pixel of a loaded view (NaN where not evaluated)."""
    return _depth_errors(loaded.pred, loaded.gt, loaded.mask)[1]


def evaluate_depth_maps(
    pred_dir: str | Path,
    gt_dir: str | Path,
    mask_dir: str | Path | None = None,
    options: DepthMetricOptions | None = None,
    views: Sequence[int] | None = None,
) -> DepthEvaluation:
    """Metrics of every predicted depth map in ``pred_dir`` (of ``views`` when given) that has ground truth
    in ``gt_dir``."""
    options = (options or DepthMetricOptions()).validate()
    results: list[DepthViewResult] = []
    parts: list[_Errors] = []
    for view in match_depth_views(pred_dir, gt_dir, mask_dir, views):
        loaded = load_view(view, options)
        errors, _ = _depth_errors(loaded.pred, loaded.gt, loaded.mask)
        parts.append(errors)
        gt_size = (loaded.gt.shape[1], loaded.gt.shape[0])
        results.append(DepthViewResult(view, errors.metrics(options), loaded.pred_size, gt_size))
    pooled = _Errors.pooled(parts)
    return DepthEvaluation(results, pooled.metrics(options), pooled.absolute, options)
