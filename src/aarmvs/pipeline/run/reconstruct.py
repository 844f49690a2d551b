"""A scene (or a folder of photos) to a fused point cloud: ``aarmvs reconstruct``.

Stages: (photos only: structure from motion, :mod:`aarmvs.sfm.colmap`) -> depth maps of every
reference view (:mod:`aarmvs.pipeline.depth.predict`, sharded over ranks under torchrun) -> filtering and
fusion (:func:`aarmvs.pipeline.fusion.fuse.fuse_scene`, rank 0) -> evaluation when ground truth is
available. The output folder's layout is :mod:`aarmvs.io.layout`'s (``settings.json``, ``summary.json``,
``fused.ply``, ``masks/``, ``evaluation/`` with ground truth, beside the depth stage's files).

Re-running resumes: finished views are kept while the depth settings are unchanged (``--overwrite``
recomputes them); fusion always runs again (it is cheap next to the network), and ``fused.ply`` and
``summary.json`` are replaced only when it succeeds; the evaluation is kept when nothing it reads changed
(:mod:`aarmvs.pipeline.run.evaluation_record`). The weights, scene and images are checked before
the folder changes, and the folder is locked for the run (:mod:`aarmvs.io.lock`).
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import torch

from aarmvs.device import resolve_device
from aarmvs.distributed import DistributedContext, setup_distributed
from aarmvs.errors import AarmvsError
from aarmvs.evaluation.evaluate import PointCloudOptions, ReportOptions, evaluate_reconstruction, find_ground_truth
from aarmvs.geometry.camera import Camera
from aarmvs.io.atomic import atomic_write_text
from aarmvs.io.lock import main_rank_output_lock
from aarmvs.io.manifest import check_output_folder
from aarmvs.io.cams import read_cam
from aarmvs.io.images import read_image, write_image
from aarmvs.io.pfm import pfm_shape, read_pfm
from aarmvs.io.photo_names import mapping_line, photo_names
from aarmvs.io.scene import read_scene
from aarmvs.pipeline.depth.options import DepthOptions
from aarmvs.io.layout import DEPTH_DIR, OutputLayout
from aarmvs.pipeline.depth.fingerprint import ResumeCheck, check_resume
from aarmvs.pipeline.depth.predict import predict_depths
from aarmvs.pipeline.depth.predictor import build_predictor
from aarmvs.pipeline.depth.previous import discard_earlier_results, refresh_output
from aarmvs.pipeline.depth.views import ViewPlan, plan_views, reference_views
from aarmvs.pipeline.depth.prepare import plan_geometry
from aarmvs.pipeline.fusion.filtering import DepthResolution
from aarmvs.pipeline.fusion.fuse import fuse_scene
from aarmvs.pipeline.fusion.warm_up import compiled_meanwhile
from aarmvs.pipeline.fusion.views import LazyViews
from aarmvs.pipeline.fusion.roi import RegionOfInterest, resolve_roi
from aarmvs.progress import StageTimer, log, log_file, note
from aarmvs.io.claim import claim_output
from aarmvs.pipeline.run.evaluation_record import evaluation_inputs, kept_report, record_report
from aarmvs.pipeline.run.options import ReconstructOptions
from aarmvs.sfm.colmap import list_photos, photo_masks, photos_to_scene
from aarmvs.view.html_report import closing_lines, write_index
from aarmvs.pipeline.run.inputs import check_run_inputs, fusion_mask_folder, ground_truth_folder, load_view_mask
from aarmvs.pipeline.run.plan import make_plan, prepare_kernels, stage_rate
from aarmvs.pipeline.run.presets import AUTO, resolve_auto, resolve_preset
from aarmvs.pipeline.depth.sweep import coverage_warning
from aarmvs.pipeline.run.plan import fusion_warnings


@dataclass
class ReconstructSummary:
    """What a reconstruction produced and where."""

    output: Path
    views: int
    computed: int
    resumed: int
    points: int
    seconds: dict[str, float]
    ply: Path
    previews: Path
    evaluation: dict | None = None
    warnings: list[str] = field(default_factory=list)
    thresholds: dict | None = None
    """The geometric test's factors per level over all views: ``pixel`` and ``depth`` ``[min, max]``."""
    outside_roi: int = 0
    """Points that passed the tests but lay outside the region of interest (dropped)."""
    photos: dict[int, str] = field(default_factory=dict)
    """The user's photo of each view (photos through SfM; files keep the view numbers)."""
    recomputed: dict[str, int] = field(default_factory=dict)
    """Finished views computed again, per reason (:mod:`aarmvs.pipeline.depth.fingerprint`)."""

    def to_dict(self) -> dict:
        values = dataclasses.asdict(self)
        for key in ("output", "ply", "previews"):
            values[key] = str(values[key])
        return values

    def describe(self) -> str:
        """The lines printed at the end of a run."""
        lines = [
            f"views: {self.views} ({self.computed} computed, {self.resumed} resumed)" + "".join(
                f"; recomputed because {reason}: {count}" for reason, count in self.recomputed.items()),
            f"points: {self.points}" + (f" ({self.outside_roi} outside the region of interest dropped)"
                                        if self.outside_roi else ""),
            *([describe_thresholds(self.thresholds)] if self.thresholds else []),
            "time: " + ", ".join(f"{name} {value:.1f} s" for name, value in self.seconds.items()),
            f"point cloud: {self.ply}",
            f"depth previews: {self.previews}",
            f"settings: {OutputLayout(self.output).settings}",
            *([mapping_line(self.photos, OutputLayout(self.output).summary.name)] if self.photos else []),
        ]
        if self.evaluation:
            lines.extend(describe_evaluation(self.evaluation, OutputLayout(self.output).report))
        return "\n".join(lines + self.warnings + closing_lines(self.output))


def describe_thresholds(thresholds: dict) -> str:
    """One line: the geometric test's factors per level (a range where they follow the depth resolution)."""
    def span(values, text):
        low, high = values
        return text(low) if math.isclose(low, high, rel_tol=1e-6) else f"{text(low)} to {text(high)}"

    return (f"geometric check per level: {span(thresholds['pixel'], lambda v: f'{v:.3g} px')}, "
            f"depth {span(thresholds['depth'], lambda v: f'1/{1 / v:.0f}')}")


def fusion_thresholds(stats: dict) -> dict:
    """The factors' overall ``[min, max]`` (keys ``pixel``, ``depth``) from the per-view fusion stats."""
    ranges = {}
    for key, name in (("pixel", "pixel_factor"), ("depth", "depth_factor")):
        values = [getattr(view, name) for view in stats.values()]
        ranges[key] = [min(low for low, _ in values), max(high for _, high in values)]
    return ranges


def describe_evaluation(report: dict, path: Path) -> list[str]:
    """Summary lines of an evaluation report."""
    if "skipped" in report:
        return [f"evaluation skipped: {report['skipped']}"]
    lines = []
    cloud = report.get("point_cloud", {}).get("metrics", {})
    if "precision" in cloud:
        thinned = f", clouds voxel-thinned at {cloud['voxel_size']:.4g}" if cloud.get("voxel_size") else ""
        lines.append(f"precision {100 * cloud['precision']:.1f}%, recall {100 * cloud['recall']:.1f}%, "
                     f"F-score {100 * cloud['fscore']:.1f}% at {cloud['threshold']:.4g} (scene units{thinned})")
    depth = report.get("depth", {}).get("scene", {})
    if "median_abs_error" in depth:
        lines.append(f"depth maps: median abs error {depth['median_abs_error']:.4g}, "
                     f"completeness {100 * depth['completeness']:.1f}%")
    lines.append(f"evaluation report: {path}")
    return lines


# Inputs ------------------------------------------------------------------------------------------------
def is_photo_folder(root: Path) -> bool:
    """A folder with image files directly in it and no scene layout (images/ or blended_images/)."""
    return root.is_dir() and not (root / "images").is_dir() and not (root / "blended_images").is_dir() \
        and bool(list_photos(root))


def load_scene(scene_root: Path, output: Path, context: DistributedContext, options: ReconstructOptions):
    """The scene to reconstruct; a folder of photos goes through SfM first (on rank 0; a finished SfM
    of the same photos and options in ``OUT/sfm_scene`` is reused)."""
    scene_root = Path(scene_root)
    if not scene_root.exists():
        raise AarmvsError(f"{scene_root}: scene folder does not exist")
    if is_photo_folder(scene_root):
        scene_dir = OutputLayout(output).sfm_scene
        error: BaseException | None = None
        if context.is_main:
            try:
                sfm = dataclasses.replace(options.sfm, masks=options.sfm.masks or options.masks or photo_masks(scene_root))
                summary = photos_to_scene(scene_root, scene_dir, sfm, options.show_progress, options.verbose,
                                          depth_side=photo_depth_side(options, context))
                log(summary.describe(), options.show_progress)
            except BaseException as caught:  # noqa: BLE001 - re-raised after the other ranks are told
                error = caught
        if not context.agree(error is None):
            if error is not None:
                raise error
            raise AarmvsError(f"{scene_root}: structure from motion failed on rank 0 (see its message)")
        scene_root = scene_dir
    return read_scene(scene_root)


def photo_depth_side(options: ReconstructOptions, context: DistributedContext) -> int:
    """The longest side of the depth stage's input on the scene SfM makes of photos (it sizes SfM's images)."""
    if options.preset != AUTO:
        return max(options.depth.prepare.max_size)
    device = resolve_device(options.depth.device, context.local_rank)
    _, depth, _ = resolve_preset("general", device, options.given.get("depth", {}), {})
    return max(depth.prepare.max_size)


# Stages ------------------------------------------------------------------------------------------------
def prepare_output(outputs: OutputLayout, scene, options: ReconstructOptions, context: DistributedContext) -> None:
    """Rank 0 sets aside results of other depth settings and saves the new settings and pairs."""
    if context.is_main:
        claim_output(outputs.root, "reconstruction")
        refresh_output(outputs, scene, options.depth, options.to_dict(), options.show_progress)
    context.agree(True)  # the other ranks look for finished views only after this


def announce_plan(scene, plan: ViewPlan, pending: list[int], predictor, device: torch.device,
                  options: ReconstructOptions, context: DistributedContext) -> None:
    """Rank 0 prints the plan line (with a time estimate when views are pending: :func:`stage_rate`)."""
    if not context.is_main:
        return
    rate = None
    if predictor is not None and pending:
        prepare_kernels(predictor, device, options.show_progress)
        rate = stage_rate(predictor, scene, plan, pending, options.depth, device)
    run_plan = make_plan(scene, plan, pending, options.depth, device, rate, ranks=context.world_size)
    log(run_plan.describe(), options.show_progress)


def prepare_predictor(options: ReconstructOptions, context: DistributedContext):
    """Every rank loads the weights before any output changes (all ranks fail together)."""
    device = resolve_device(options.depth.device, context.local_rank)
    return together(context, lambda: build_predictor(options.depth, device),
                    "another rank could not load the weights (see its message above)")


def together(context: DistributedContext, work, other_failed: str):
    """Runs ``work()`` on every rank; when it fails on one, every rank raises (that one its own error)."""
    error: BaseException | None = None
    result = None
    try:
        result = work()
    except BaseException as caught:  # noqa: BLE001 - re-raised after the other ranks are told
        error = caught
    if not context.agree(error is None):
        if error is not None:
            raise error
        raise AarmvsError(other_failed)
    return result


def resume_check(scene, outputs: OutputLayout, plan: ViewPlan, options: ReconstructOptions) -> ResumeCheck:
    """Which finished views of ``outputs`` match what would make them now (the others are computed)."""
    return check_resume(outputs, scene, plan.ids, plan.sets, plan.hypotheses, options.depth,
                        resume=not options.overwrite)


def run_depth_stage(scene, outputs: OutputLayout, plan: ViewPlan, options: ReconstructOptions,
                    context: DistributedContext, predictor, check: ResumeCheck,
                    after_plan: Callable[[], None] = lambda: None):
    """Every rank computes its share of the views (``check``: :func:`resume_check` of them all); all ranks
    then meet (and fail together). ``after_plan`` runs once the plan is said (its kernels loaded and timed)."""

    def work():
        device = resolve_device(options.depth.device, context.local_rank)
        announce_plan(scene, plan, list(check.stale), predictor, device, options, context)
        after_plan()
        return predict_depths(scene, outputs, options.depth, predictor, plan.only(context.shard(list(plan.ids))),
                              resume=not options.overwrite, show_progress=options.show_progress and context.is_main,
                              check=check)

    return together(context, work, "another rank failed while computing depth maps (see its message above)")


def load_depth_outputs(outputs: OutputLayout, ids: list[int], device: torch.device, refine: str = "none",
                       keep: Callable[[int], np.ndarray] | None = None):
    """The depth maps, confidences, cameras, images and depth resolutions of the finished views, for fusion.

    The cameras and resolutions are read now; the maps and images are read as fusion asks for them
    (:class:`aarmvs.pipeline.fusion.views.LazyViews`: a few views in memory at a time). ``keep``: a view's
    bool ``(H, W)`` mask; depth and confidence are 0 outside it.
    """
    def pixels(view_id: int, path: Path) -> torch.Tensor:
        values = torch.from_numpy(np.ascontiguousarray(read_pfm(path), dtype=np.float32)).to(device)
        if keep is not None:
            values = torch.where(torch.from_numpy(keep(view_id)).to(device), values, torch.zeros_like(values))
        return values

    cameras, resolutions = {}, {}
    for view_id in ids:
        height, width = pfm_shape(outputs.depth(view_id))
        cam = read_cam(outputs.cam(view_id))
        cameras[view_id] = Camera.from_extrinsic(cam.intrinsic, cam.extrinsic, width, height)
        resolutions[view_id] = DepthResolution.from_cam(cam, refine, str(outputs.cam(view_id)))
    depths = LazyViews(ids, lambda v: pixels(v, outputs.depth(v)))
    confidences = LazyViews(ids, lambda v: pixels(v, outputs.confidence(v)))
    images = LazyViews(ids, lambda v: read_image(outputs.image(v)))
    return depths, confidences, cameras, images, resolutions


def fusion_kernels_meanwhile(options: ReconstructOptions, context: DistributedContext, show: bool):
    """On the rank that fuses: the CPU fusion kernels' helper for the depth stage to start on a first run
    (:func:`aarmvs.pipeline.fusion.warm_up.compiled_meanwhile`)."""
    return compiled_meanwhile(resolve_device(options.depth.device) if context.is_main else None, show)


def fuse_outputs(outputs: OutputLayout, scene, ids: list[int], options: ReconstructOptions,
                 mask_dir: Path | None = None, roi: RegionOfInterest | None = None):
    """Filters and fuses the depth maps (pixels outside ``mask_dir``'s masks dropped first, points outside
    ``roi`` after); writes ``fused.ply`` (the points as each view makes them), ``masks/%08d.png`` and the
    box used (``roi.json``)."""
    device = resolve_device(options.depth.device)
    cloud_path = outputs.fused_cloud
    keep = None if mask_dir is None else (lambda view_id: load_view_mask(mask_dir, scene.views[view_id], options.depth))
    depths, confidences, cameras, images, resolutions = load_depth_outputs(outputs, ids, device, options.depth.refine,
                                                                           keep)
    pairs = {ref: [src for src, _ in sources] for ref, sources in scene.pairs.items()}
    result = fuse_scene(depths, confidences, cameras, images, pairs, options.fusion, progress=options.show_progress,
                        resolutions=resolutions, roi=roi, output=cloud_path)
    for view_id, masks in result.masks.items():
        write_image(outputs.mask(view_id), masks.final.astype(np.uint8) * 255)
    if roi is not None:
        atomic_write_text(outputs.roi, json.dumps(roi.to_dict(), indent=2) + "\n")
    else:
        (outputs.roi).unlink(missing_ok=True)  # fused.ply no longer follows it
    return result


# Evaluation ---------------------------------------------------------------------------------------------
def median_depth(gt_depth_dir: Path | None, ids: list[int], predicted: dict[int, np.ndarray]) -> float:
    """The median ground-truth depth over the reference views (the predicted depths where gt has none)."""
    values = []
    for view_id in ids:
        path = gt_depth_dir / f"{view_id:08d}.pfm" if gt_depth_dir is not None else None
        depth = np.asarray(read_pfm(path) if path is not None and path.is_file() else predicted[view_id])
        values.append(depth[np.isfinite(depth) & (depth > 0)])
    values = np.concatenate(values) if values else np.zeros(0)
    if values.size == 0:
        raise AarmvsError("no valid depth to set the evaluation distance from; give --eval-distance")
    return float(np.median(values))


def crops_or_pads(scene, ids: list[int], options: DepthOptions) -> bool:
    """True when some view's network input is cropped or padded (depth maps then miss gt alignment)."""
    prepare = options.prepare
    return any(plan_geometry(*scene.views[v].camera.size, prepare).offset != (0, 0) for v in ids)


def evaluate(gt: Path, scene, outputs: OutputLayout, ids: list[int], options: ReconstructOptions) -> dict:
    """The evaluation report (``OUT/evaluation/``): depth maps and fused-cloud precision/recall.

    The precision/recall distance is ``--eval-distance``, or ``--eval-fraction`` of the median
    ground-truth depth. Depth maps are skipped when the input was cropped or padded (they would not
    align with the full-resolution ground truth).
    """
    truth = find_ground_truth(gt)
    aligned = not crops_or_pads(scene, ids, options.depth)
    if truth["cloud"] is None and not (aligned and truth["depth"] is not None):
        return {"skipped": f"{gt}: no ground-truth points, and no depth maps that align with the input"}
    evaluation = options.evaluation
    threshold = evaluation.distance
    if threshold is None:
        predicted = {v: read_pfm(outputs.depth(v)) for v in ids}
        threshold = evaluation.distance_fraction * median_depth(truth["depth"], ids, predicted)
    claim_output(outputs.evaluation, "evaluation")  # so that `aarmvs evaluate -o OUT/evaluation` may rewrite it
    inputs = evaluation_inputs(evaluation_files(truth, scene, outputs, ids, aligned), scene, ids,
                               {"threshold": float(threshold).hex(), "aligned": aligned, "views": list(ids),
                                "plots": evaluation.plots, "ground_truth": str(Path(gt).resolve())})
    report = None if options.overwrite else kept_report(outputs.evaluation, inputs)
    if report is not None:
        log("evaluation: nothing it reads changed, its report is kept", options.show_progress)
    else:
        report = evaluate_reconstruction(
            outputs.root, gt, report_dir=outputs.evaluation, cloud_options=PointCloudOptions(threshold=threshold),
            pred_cloud=outputs.fused_cloud, depth_subdir=DEPTH_DIR if aligned else "depth-not-aligned",
            report_options=ReportOptions(plots=evaluation.plots, error_ply=evaluation.plots), depth_views=ids,
        )
        record_report(outputs.evaluation, inputs)
    if not aligned:
        report["depth_note"] = "depth maps not evaluated: the network input was cropped or padded"
    return report


def evaluation_files(truth: dict, scene, outputs: OutputLayout, ids: list[int], aligned: bool) -> list[Path]:
    """Every file :func:`evaluate` reads: the fused cloud, the depth maps (when aligned), the reference views'
    images and the ground truth's files."""
    files = [outputs.fused_cloud, *(scene.views[v].image_path for v in ids)]
    if aligned:
        files += [outputs.depth(v) for v in ids if outputs.depth(v).is_file()]
    for folder in (truth["depth"], truth["mask"]):
        if folder is not None:
            files += [path for path in sorted(Path(folder).iterdir()) if path.is_file()]
    if truth["cloud"] is not None:
        files.append(truth["cloud"])
    return files


def mask_coverage(points: np.ndarray, cameras: dict, masks: dict) -> dict[int, float]:
    """Per view, the share of mask pixels that some point projects into (in front of the camera).

    ``cameras`` and ``masks`` (bool ``(H, W)``) per view at the same resolution.
    """
    coverage = {}
    for view_id, camera in cameras.items():
        mask = masks[view_id]
        uv, z = camera.project(points)
        columns, rows = np.round(uv[:, 0]).astype(np.int64), np.round(uv[:, 1]).astype(np.int64)
        inside = (z > 0) & (columns >= 0) & (columns < camera.width) & (rows >= 0) & (rows < camera.height)
        hit = np.zeros(mask.shape, dtype=bool)
        hit[rows[inside], columns[inside]] = True
        coverage[view_id] = float((hit & mask).sum() / max(int(mask.sum()), 1))
    return coverage


# The command ---------------------------------------------------------------------------------------------
def reconstruct(scene_root: str | Path, output: str | Path, options: ReconstructOptions) -> ReconstructSummary | None:
    """Runs every stage; returns the summary on rank 0 (None on the other ranks)."""
    options = options.validate()
    output = Path(output)
    check_output_folder(output, "reconstruction", inputs=reconstruct_inputs(scene_root, options))
    context = setup_distributed(options.depth.device)
    try:
        return _reconstruct(Path(scene_root), output, options, context)
    finally:
        context.close()


def _reconstruct(scene_root: Path, output: Path, options: ReconstructOptions,
                 context: DistributedContext) -> ReconstructSummary | None:
    """Holds the output lock (rank 0) for every stage; rank 0 also keeps ``log.txt``."""
    with main_rank_output_lock(output, "reconstruct", context):
        if not context.is_main:
            return _run_stages(scene_root, output, options, context)
        with log_file(OutputLayout(output).log, deferred=True):  # opened by the first write (a failed check leaves none)
            note("settings: " + json.dumps(options.to_dict(), default=str))
            summary = _run_stages(scene_root, output, options, context)
            note(summary.describe())
        return summary


def reconstruct_inputs(scene_root: str | Path, options: ReconstructOptions) -> list:
    """The paths a reconstruction reads (the output may be none of them, nor a folder above one)."""
    from aarmvs.model.weights import RELEASED

    weights = None if options.depth.weights in RELEASED else options.depth.weights
    return [scene_root, options.evaluation.gt, options.masks, weights]


def resolved_options(options: ReconstructOptions, scene, context: DistributedContext) -> ReconstructOptions:
    """``auto`` replaced by the preset it stands for on this scene and device (other presets unchanged)."""
    if options.preset != AUTO:
        return options
    device = resolve_device(options.depth.device, context.local_rank)
    name, depth, fusion = resolve_auto(scene, device, options.given.get("depth", {}), options.given.get("fusion", {}))
    resolved = dataclasses.replace(options, preset=f"{AUTO}:{name}", depth=depth, fusion=fusion)
    resolved.validate()
    return resolved


def _run_stages(scene_root: Path, output: Path, options: ReconstructOptions,
                context: DistributedContext) -> ReconstructSummary | None:
    timer = StageTimer()
    show = options.show_progress and context.is_main
    photos = is_photo_folder(Path(scene_root))
    with timer.stage("sfm" if photos else "scene"):
        scene = load_scene(scene_root, output, context, options)
        if options.preset == "auto":
            options = resolved_options(options, scene, context)
            note("resolved settings: " + json.dumps(options.to_dict(), default=str))
        outputs = OutputLayout(output)
        ids = reference_views(scene, options.depth)
        plan = plan_views(scene, ids, options.depth)
        check_run_inputs(scene, scene_root, ids, options, photos)
        roi = resolve_roi(options.roi, scene.root)  # a bad box fails before the network runs
        predictor = prepare_predictor(options, context)  # the weights load before any output changes
        prepare_output(outputs, scene, options, context)
        check = resume_check(scene, outputs, plan, options)
        finished_before = len(ids) - len(check.stale)
    if options.preset.startswith("auto:"):
        log(f"preset: {options.preset} ({'DTU-like cams' if options.preset == 'auto:dtu' else 'cams with a far end'})",
            show)
    if roi is not None:
        log(roi.describe(), show)
    warning = coverage_warning(scene, ids, options.depth.sweep())
    if warning and context.is_main:
        log(warning)
    with fusion_kernels_meanwhile(options, context, show) as fusion_kernels:
        with timer.stage("depth"):
            log(f"depth maps of {len(ids)} views ({context.world_size} rank(s))", show)
            run_depth_stage(scene, outputs, plan, options, context, predictor, check, fusion_kernels.start)
        if not context.is_main:
            return None
        with timer.stage("fusion"):
            fusion_kernels.finish(show)
            log("filtering and fusion", show)
            fused = fuse_outputs(outputs, scene, ids, options, fusion_mask_folder(scene, options, photos), roi)
    warnings = poor_fusion_warnings(outputs, ids, fused.point_count, options.depth)
    for line in warnings:
        log(line)
    evaluation = None
    gt = ground_truth_folder(scene_root, options.evaluation)
    if gt is not None:
        with timer.stage("evaluation"):
            log("evaluation against the ground truth", show)
            evaluation = evaluate(gt, scene, outputs, ids, options)
    summary = ReconstructSummary(output, len(ids), len(ids) - finished_before, finished_before, fused.point_count,
                                 dict(timer.seconds), outputs.fused_cloud, outputs.depth_preview_dir, evaluation,
                                 warnings, fusion_thresholds(fused.stats),
                                 sum(view.outside_roi for view in fused.stats.values()), photo_names(output),
                                 check.recomputed())
    summary.seconds["total"] = timer.total
    record = {**summary.to_dict(), "settings": options.to_dict()}  # what fused.ply was made with
    atomic_write_text(outputs.summary, json.dumps(record, indent=2, default=float) + "\n")
    discard_earlier_results(outputs, ids, show)
    write_index(output)
    return summary


def poor_fusion_warnings(outputs: OutputLayout, ids: list[int], points: int, options: DepthOptions) -> list[str]:
    """:func:`aarmvs.pipeline.run.plan.fusion_warnings` on the written depth maps and their sweeps."""
    depths, sweeps = {}, {}
    for view_id in ids:
        cam = read_cam(outputs.cam(view_id))
        depths[view_id] = np.asarray(read_pfm(outputs.depth(view_id)))
        sweeps[view_id] = (cam.depth_min, cam.depth_max, cam.num_depth)
    user_range = any(value is not None for value in (options.interval_scale, options.depth_min, options.depth_max))
    return fusion_warnings(points, depths, sweeps, user_range)
