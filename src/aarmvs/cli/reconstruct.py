"""``aarmvs reconstruct``: a scene or a folder of photos to a fused point cloud."""

from __future__ import annotations

import argparse
from pathlib import Path

from aarmvs.cli._common import add_command

FUSION_FLAGS = {
    "confidence": "confidence_threshold",
    "max_sources": "max_sources",
    "pixel_factor": "pixel_factor",
    "depth_factor": "depth_factor",
    "average_level": "average_level",
}


def register(subparsers) -> None:
    from aarmvs.cli.depth import add_depth_arguments
    from aarmvs.pipeline.run import presets
    from aarmvs.cli.sfm import add_sfm_arguments
    from aarmvs.pipeline.run.presets import PRESET_NAMES, TANKS_SIZES

    parser = add_command(
        subparsers, "reconstruct", "depth maps, filtering and fusion of a scene (or of a folder of photos)",
        description="Reconstructs SCENE (MVSNet or BlendedMVS layout, or a folder holding only photos, which first "
        "goes through structure from motion with pycolmap) into OUT/fused.ply. Re-running resumes finished views. "
        "Under `torchrun --nproc-per-node K` the views are shared among K processes.",
    )
    parser.epilog = presets.__doc__.replace("``", "")  # the preset table: what each "None" default becomes
    parser.add_argument("scene", help="scene folder, or a folder of photos")
    parser.add_argument("-o", "--output", required=True, help="output folder")
    parser.add_argument("--preset", choices=PRESET_NAMES, default=None,
                        help="settings to start from (None: the --config file's, else auto)")
    parser.add_argument("--config", type=Path, default=None,
                        help="settings of an earlier run (its settings.json) or a TOML file; flags override it")
    parser.add_argument("--masks", type=Path, default=None,
                        help="one mask per view, named like the image (NAME.png or NAME; nonzero = keep), applied to "
                             "the depth maps before fusion and to SfM features (None: the scene's masks/ folder)")
    parser.add_argument("--verbose", action="store_true", help="also COLMAP's own log")
    parser.add_argument("--tanks-size", choices=tuple(TANKS_SIZES), default="1024",
                        help="width of the tanks preset's input (the authors use 1024 or 960 per scene)")
    add_depth_arguments(parser, None)
    add_sfm_arguments(parser)
    fusion = parser.add_argument_group("filtering and fusion", "each value defaults to the --preset's (shown as None)")
    fusion.add_argument("--confidence", type=float, default=None, help="keep pixels whose confidence is at least this")
    fusion.add_argument("--max-sources", type=int, default=None, help="source views of the geometric check")
    fusion.add_argument("--pixel-factor", type=float, default=None, help="reprojection error per consistency level (px)")
    fusion.add_argument("--depth-factor", type=float, default=None, help="relative depth difference per level")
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
    from aarmvs.cli.sfm import sfm_options_from_args
    from aarmvs.pipeline.run.config import read_config
    from aarmvs.pipeline.run.presets import AUTO, preset_depth_options, preset_fusion_options, with_overrides
    from aarmvs.pipeline.run.reconstruct import EvaluationOptions, ReconstructOptions

    config = read_config(args.config) if args.config is not None else {"preset": None, "depth": {}, "fusion": {}}
    preset = args.preset or config["preset"] or AUTO
    flags_fusion = {field: getattr(args, flag) for flag, field in FUSION_FLAGS.items()}
    given = {"depth": _given(config["depth"], depth_overrides(args)), "fusion": _given(config["fusion"], flags_fusion)}
    depth = with_overrides(preset_depth_options(preset, args.tanks_size), given["depth"])
    fusion = with_overrides(preset_fusion_options(preset), given["fusion"])
    evaluation = EvaluationOptions(gt=args.gt, distance_fraction=args.eval_fraction, distance=args.eval_distance,
                                   plots=not args.no_eval_plots)
    return ReconstructOptions(preset=preset, depth=depth, fusion=fusion, evaluation=evaluation, given=given,
                              masks=args.masks, sfm=sfm_options_from_args(args), overwrite=args.overwrite,
                              show_progress=not args.quiet, verbose=args.verbose)


def _given(config: dict, flags: dict) -> dict:
    """The config file's values with every flag that was given on top."""
    return {**config, **{key: value for key, value in flags.items() if value is not None}}


def run(args: argparse.Namespace) -> int:
    from aarmvs.pipeline.run.reconstruct import reconstruct

    summary = reconstruct(args.scene, args.output, options_from_args(args))
    if summary is not None:
        print(summary.describe())
    return 0
