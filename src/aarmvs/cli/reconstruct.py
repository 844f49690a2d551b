"""``aarmvs reconstruct``: a scene or a folder of photos to a fused point cloud."""

from __future__ import annotations

import argparse
from pathlib import Path

from aarmvs.cli._common import add_command, parse_id_list

FUSION_FLAGS = {
    "confidence": "confidence_threshold",
    "max_sources": "max_sources",
    "pixel_factor": "pixel_factor",
    "depth_factor": "depth_factor",
    "average_level": "average_level",
    "levels": "levels",
}


def register(subparsers) -> None:
    from aarmvs.cli.depth import add_depth_arguments
    from aarmvs.pipeline.run import presets
    from aarmvs.pipeline.run.presets import PRESETS, TANKS_SIZES

    parser = add_command(
        subparsers, "reconstruct", "depth maps, filtering and fusion of a scene (or of a folder of photos)",
        description="Reconstructs SCENE (MVSNet or BlendedMVS layout, or a folder holding only photos, which first "
        "goes through structure from motion with pycolmap) into OUT/fused.ply. Re-running resumes finished views. "
        "Under `torchrun --nproc-per-node K` the views are shared among K processes.",
    )
    parser.epilog = presets.__doc__.replace("``", "")  # the preset table: what each "None" default becomes
    parser.add_argument("scene", help="scene folder, or a folder of photos")
    parser.add_argument("-o", "--output", required=True, help="output folder")
    parser.add_argument("--preset", choices=tuple(PRESETS), default="dtu", help="settings to start from")
    parser.add_argument("--tanks-size", choices=tuple(TANKS_SIZES), default="1024",
                        help="width of the tanks preset's input (the authors use 1024 or 960 per scene)")
    add_depth_arguments(parser, None)
    fusion = parser.add_argument_group("filtering and fusion", "each value defaults to the --preset's (shown as None)")
    fusion.add_argument("--confidence", type=float, default=None, help="keep pixels whose confidence is at least this")
    fusion.add_argument("--max-sources", type=int, default=None, help="source views of the geometric check")
    fusion.add_argument("--pixel-factor", type=float, default=None,
                        help="reprojection error per consistency level (px); unset: the paper's 0.25 scaled "
                             "with the depth resolution")
    fusion.add_argument("--depth-factor", type=float, default=None,
                        help="relative depth difference per level; unset: the paper's 1/1300 scaled with the "
                             "depth resolution")
    fusion.add_argument("--levels", type=parse_id_list, default=None, metavar="LEVELS",
                        help="consistency levels i (i sources within i x the factors), e.g. 2-10 (the paper's) or 1-10")
    fusion.add_argument("--average-level", choices=("loosest", "strictest"), default=None,
                        help="which passing level's agreeing sources are averaged")
    evaluation = parser.add_argument_group("evaluation")
    evaluation.add_argument("--gt", type=Path, default=None,
                            help="ground truth: a folder with depth/, mask/, points.ply (default: SCENE/gt if present) "
                                 "or a PLY of points")
    evaluation.add_argument("--eval-fraction", type=float, default=0.01,
                            help="precision/recall distance as a fraction of the median gt depth")
    evaluation.add_argument("--eval-distance", type=float, default=None, help="an absolute distance instead")
    evaluation.add_argument("--no-eval-plots", action="store_true", help="only the numbers: no plots or error PLYs")
    parser.set_defaults(func=run)


def options_from_args(args: argparse.Namespace):
    """The effective ReconstructOptions: the preset, then every flag that was given."""
    from aarmvs.cli.depth import depth_overrides
    from aarmvs.pipeline.run.presets import preset_depth_options, preset_fusion_options, with_overrides
    from aarmvs.pipeline.run.reconstruct import EvaluationOptions, ReconstructOptions

    depth = with_overrides(preset_depth_options(args.preset, args.tanks_size), depth_overrides(args))
    fusion = with_overrides(preset_fusion_options(args.preset),
                            {field: getattr(args, flag) for flag, field in FUSION_FLAGS.items()})
    evaluation = EvaluationOptions(gt=args.gt, distance_fraction=args.eval_fraction, distance=args.eval_distance,
                                   plots=not args.no_eval_plots)
    return ReconstructOptions(preset=args.preset, depth=depth, fusion=fusion, evaluation=evaluation,
                              overwrite=args.overwrite, show_progress=not args.quiet)


def run(args: argparse.Namespace) -> int:
    from aarmvs.pipeline.run.reconstruct import reconstruct

    summary = reconstruct(args.scene, args.output, options_from_args(args))
    if summary is not None:
        print(summary.describe())
    return 0
