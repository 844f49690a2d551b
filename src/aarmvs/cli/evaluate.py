"""``aarmvs evaluate PRED --gt GT -o REPORT``: depth-map or point-cloud evaluation with a report."""

from __future__ import annotations

import argparse
from pathlib import Path

from aarmvs.cli._common import add_command
from aarmvs.cli._options import Flag, add_option_flags, given_options
from aarmvs.evaluation.options import DepthMetricOptions, DtuOptions, PointCloudOptions, ReportOptions, TanksOptions

_DESCRIPTION = """\
Evaluates a reconstruction and writes REPORT/report.json, metrics.csv, plots/*.png and error-coloured PLYs.

PRED is either
  a PLY file: compared with the GT PLY; the DTU protocol with --dtu-mask and --dtu-plane (lengths in mm),
    Tanks and Temples with --tau or --tanks-scene (plus --tanks-crop, --tanks-align), otherwise the
    generic comparison (--bbox, --thin, --max-dist, --threshold; with a threshold both clouds are
    voxel-thinned at --voxel-factor x threshold first, as Tanks and Temples: --area-weighting none for
    the raw clouds);
  a folder: its depth/*.pfm (or the folder's own PFMs) against GT depth maps: GT may be a synthetic
    scene root (gt/depth, gt/mask, gt/points.ply), a folder with depth/ and mask/, or a folder of PFMs;
    when PRED holds one fused .ply and GT a points.ply, the clouds are compared too.
"""


# Flag names that differ from the fields' (--flag-name): kept as the command has always spelled them.
CLOUD_FLAGS = {
    "max_distance": Flag(("--max-dist",)),
    "bbox": Flag(metavar=("XMIN", "YMIN", "ZMIN", "XMAX", "YMAX", "ZMAX")),
    "thin_distance": Flag(("--thin",)),
    "error_color_max": Flag(("--color-max",)),
}
DTU_FLAGS = {"thin_distance": Flag(("--dtu-thin",)), "max_distance": Flag(("--dtu-max-dist",)),
             "block_size": Flag(("--dtu-block-size",))}
TANKS_FLAGS = {"voxel_factor": Flag(("--tanks-voxel-factor",)), "curve_stretch": Flag(("--tanks-curve-stretch",)),
               "curve_steps_per_tau": Flag(("--tanks-curve-steps",)),
               "backend": Flag(("--tanks-backend",), metavar="{auto,open3d,numpy}")}
REPORT_FLAGS = {"error_ply": Flag(("--ply",)), "max_view_plots": Flag(("--view-plots",))}


def register(subparsers) -> None:
    p = add_command(subparsers, "evaluate", "evaluate depth maps or a point cloud against ground truth", _DESCRIPTION)
    p.add_argument("pred", help="predicted PLY file, or an output folder with depth/*.pfm")
    p.add_argument("--gt", required=True, help="ground truth: a PLY (for a PLY prediction) or a folder")
    p.add_argument("-o", "--output", required=True, help="report folder (created)")
    cloud = p.add_argument_group("point clouds")
    add_option_flags(cloud, PointCloudOptions, base=PointCloudOptions(), flags=CLOUD_FLAGS)
    add_option_flags(cloud, DtuOptions, base=DtuOptions(), flags=DTU_FLAGS, skip=("seed",), prefix="dtu")
    add_option_flags(cloud, TanksOptions, base=TanksOptions(), flags=TANKS_FLAGS, skip=("tau",), prefix="tanks")
    cloud.add_argument(
        "--pred-cloud", default=None, help="folder mode: the fused cloud to compare (unset: the only PLY in PRED)"
    )
    depth = p.add_argument_group("depth maps")
    add_option_flags(depth, DepthMetricOptions, base=DepthMetricOptions())
    depth.add_argument("--gt-mask", default=None, help="folder of GT masks (unset: mask/ beside the GT depth maps)")
    depth.add_argument("--depth-subdir", default="depth", help="folder of predicted PFMs inside PRED")
    out = p.add_argument_group("report")
    add_option_flags(out, ReportOptions, base=ReportOptions(), flags=REPORT_FLAGS)
    p.set_defaults(func=run)


def options_from_args(args: argparse.Namespace) -> tuple[PointCloudOptions, DepthMetricOptions, ReportOptions]:
    """The evaluation options the flags give (``--seed`` seeds the DTU thinning too)."""
    cloud = given_options(args, PointCloudOptions)
    dtu = DtuOptions(**given_options(args, DtuOptions, "dtu"), seed=cloud["seed"])
    tanks = TanksOptions(**given_options(args, TanksOptions, "tanks"))
    depth = DepthMetricOptions(**given_options(args, DepthMetricOptions))
    return PointCloudOptions(**cloud, dtu=dtu, tanks=tanks), depth, ReportOptions(**given_options(args, ReportOptions))


def run(args: argparse.Namespace) -> int:
    import json

    from aarmvs.errors import file_error
    from aarmvs.io.lock import output_lock
    from aarmvs.io.manifest import check_output_folder
    from aarmvs.io.claim import claim_output
    from aarmvs.view.html_report import write_index
    from aarmvs.evaluation.evaluate import (
        evaluate_depth,
        evaluate_point_cloud,
        evaluate_reconstruction,
        find_ground_truth,
        json_ready,
    )

    cloud_options, depth_options, report_options = options_from_args(args)
    pred, gt = Path(args.pred), Path(args.gt)
    if not pred.exists():
        raise file_error(pred, "prediction not found")
    inputs = [pred, gt, args.gt_mask, args.pred_cloud]
    check_output_folder(args.output, "evaluation", inputs=inputs)
    if pred.is_dir():
        from aarmvs.view.html_report import check_page_inputs

        check_page_inputs(pred)  # the page written at the end shows them: a malformed one stops the run first
    with output_lock(args.output, "evaluate"):  # one run at a time per report folder
        claim_output(Path(args.output), "evaluation")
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
        page = write_index(Path(args.output), evaluation_dir=args.output)  # only -o is written, never PRED
    print(json.dumps(json_ready(_summary(report)), indent=2))
    print(f"report written to {Path(args.output) / 'report.json'}")
    print(f"HTML report: {page}")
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
