"""``aarmvs evaluate PRED --gt GT -o REPORT``: depth-map or point-cloud evaluation with a report."""

from __future__ import annotations

import argparse

from aarmvs.cli._common import add_command

_DESCRIPTION = """\
Evaluates a reconstruction and writes REPORT/report.json, metrics.csv, plots/*.png and error-coloured PLYs.

PRED is either
  a PLY file: compared with the GT PLY; the DTU protocol with --dtu-mask and --dtu-plane (lengths in mm),
    Tanks and Temples with --tau or --tanks-scene (plus --tanks-crop, --tanks-align), otherwise the
    generic comparison (--bbox, --thin, --max-dist, --threshold);
  a folder: its depth/*.pfm (or the folder's own PFMs) against GT depth maps: GT may be a synthetic
    scene root (gt/depth, gt/mask, gt/points.ply), a folder with depth/ and mask/, or a folder of PFMs;
    when PRED holds one fused .ply and GT a points.ply, the clouds are compared too.
"""


def register(subparsers) -> None:
    p = add_command(subparsers, "evaluate", "evaluate depth maps or a point cloud against ground truth", _DESCRIPTION)
    p.add_argument("pred", help="predicted PLY file, or an output folder with depth/*.pfm")
    p.add_argument("--gt", required=True, help="ground truth: a PLY (for a PLY prediction) or a folder")
    p.add_argument("-o", "--output", required=True, help="report folder (created)")
    cloud = p.add_argument_group("point clouds")
    cloud.add_argument("--dtu-mask", default=None, help="DTU ObsMask<scan>_10.mat (DTU protocol)")
    cloud.add_argument("--dtu-plane", default=None, help="DTU Plane<scan>.mat (DTU protocol)")
    cloud.add_argument("--dtu-thin", type=float, default=0.2, help="DTU: minimum spacing of kept predicted points (mm)")
    cloud.add_argument("--dtu-max-dist", type=float, default=20.0, help="DTU: discard distances at or above this (mm)")
    cloud.add_argument("--tau", type=float, default=None, help="Tanks and Temples: the scene's distance threshold")
    cloud.add_argument("--tanks-scene", default=None, help="Tanks and Temples training scene name (sets --tau)")
    cloud.add_argument("--tanks-crop", default=None, help="Tanks and Temples crop volume JSON")
    cloud.add_argument("--tanks-align", default=None, help="4x4 alignment (text) applied to the prediction")
    cloud.add_argument(
        "--tanks-voxel-factor", type=float, default=0.5, help="Tanks: voxel size as a fraction of tau (0 = none)"
    )
    cloud.add_argument("--threshold", type=float, default=None, help="generic: F-score distance")
    cloud.add_argument("--max-dist", type=float, default=None, help="generic: discard distances at or above this")
    cloud.add_argument(
        "--bbox", type=float, nargs=6, default=None, metavar=("XMIN", "YMIN", "ZMIN", "XMAX", "YMAX", "ZMAX"),
        help="generic: evaluate only points inside this box",
    )
    cloud.add_argument("--thin", type=float, default=None, help="generic: thin the prediction to this spacing first")
    cloud.add_argument("--seed", type=int, default=0, help="seed of the random thinning order (DTU and generic)")
    cloud.add_argument(
        "--color-max", type=float, default=None,
        help="top of the PLY error colour scale (unset: DTU 10%% of the cut-off, Tanks tau, "
        "generic the threshold or half the plotted range)",
    )
    cloud.add_argument(
        "--pred-cloud", default=None, help="folder mode: the fused cloud to compare (unset: the only PLY in PRED)"
    )
    depth = p.add_argument_group("depth maps")
    depth.add_argument(
        "--abs-thresholds", type=float, nargs="+", default=[2.0, 4.0, 8.0], help="absolute error thresholds"
    )
    depth.add_argument(
        "--rel-thresholds", type=float, nargs="+", default=[0.01, 0.02], help="relative error thresholds (fractions)"
    )
    depth.add_argument("--gt-mask", default=None, help="folder of GT masks (unset: mask/ beside the GT depth maps)")
    depth.add_argument("--depth-subdir", default="depth", help="folder of predicted PFMs inside PRED")
    out = p.add_argument_group("report")
    out.add_argument("--no-plots", action="store_true", help="write no PNG figures")
    out.add_argument("--no-ply", action="store_true", help="write no error-coloured PLY")
    out.add_argument("--view-plots", type=int, default=6, help="number of per-view depth figures")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import json
    from pathlib import Path

    from aarmvs.errors import file_error
    from aarmvs.io.lock import output_lock
    from aarmvs.evaluation.depth import DepthOptions
    from aarmvs.evaluation.dtu import DtuOptions
    from aarmvs.evaluation.report import (
        PointCloudOptions,
        ReportOptions,
        evaluate_depth,
        evaluate_point_cloud,
        evaluate_reconstruction,
        find_ground_truth,
        json_ready,
    )
    from aarmvs.evaluation.tanks import TanksOptions

    cloud_options = PointCloudOptions(
        dtu_mask=args.dtu_mask, dtu_plane=args.dtu_plane,
        dtu=DtuOptions(thin_distance=args.dtu_thin, max_distance=args.dtu_max_dist, seed=args.seed),
        tau=args.tau, tanks_scene=args.tanks_scene, tanks_crop=args.tanks_crop, tanks_align=args.tanks_align,
        tanks=TanksOptions(voxel_factor=args.tanks_voxel_factor),
        threshold=args.threshold, max_distance=args.max_dist, bbox=tuple(args.bbox) if args.bbox else None,
        thin_distance=args.thin, seed=args.seed, error_color_max=args.color_max,
    )
    depth_options = DepthOptions(abs_thresholds=tuple(args.abs_thresholds), rel_thresholds=tuple(args.rel_thresholds))
    report_options = ReportOptions(plots=not args.no_plots, error_ply=not args.no_ply, max_view_plots=args.view_plots)
    pred, gt = Path(args.pred), Path(args.gt)
    if not pred.exists():
        raise file_error(pred, "prediction not found")
    with output_lock(args.output, "evaluate"):  # one run at a time per report folder
        if pred.is_file():
            if pred.suffix.lower() != ".ply":
                raise file_error(pred, "a prediction file must be a .ply point cloud (or give a folder of depth maps)")
            report = evaluate_point_cloud(pred, gt, cloud_options, args.output, report_options)
        elif args.gt_mask is not None or not (pred / args.depth_subdir).is_dir():
            truth = find_ground_truth(gt)
            depth_dir = pred / args.depth_subdir if (pred / args.depth_subdir).is_dir() else pred
            if truth["depth"] is None:
                raise file_error(gt, "no ground-truth depth maps (.pfm) found")
            report = evaluate_depth(depth_dir, truth["depth"], args.gt_mask or truth["mask"], depth_options,
                                    args.output, report_options, scene_root=truth["scene"])
        else:
            report = evaluate_reconstruction(pred, gt, args.output, depth_options, cloud_options, report_options,
                                             pred_cloud=args.pred_cloud, depth_subdir=args.depth_subdir)
    print(json.dumps(json_ready(_summary(report)), indent=2))
    print(f"report written to {Path(args.output) / 'report.json'}")
    return 0


def _summary(report: dict) -> dict:
    """The headline numbers for the terminal."""
    summary = {}
    if "depth" in report:
        summary["depth (scene)"] = report["depth"]["scene"]
    if "point_cloud" in report:
        metrics = {k: v for k, v in report["point_cloud"]["metrics"].items() if not isinstance(v, dict)}
        summary[f"point cloud ({report['point_cloud']['protocol']})"] = metrics
    return summary
