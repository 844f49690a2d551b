"""``aarmvs reconstruct``: a scene or a folder of photos to a fused point cloud."""

from __future__ import annotations

import argparse
from dataclasses import fields
from pathlib import Path

from aarmvs.cli._common import add_command, group_first
from aarmvs.cli._options import Flag, add_option_flags, given_options, show_value
from aarmvs.cli.depth import DEPTH_FLAGS, add_depth_arguments, depth_overrides
from aarmvs.pipeline.depth.options import DepthOptions
from aarmvs.pipeline.fusion.options import FusionOptions
from aarmvs.pipeline.run import presets
from aarmvs.pipeline.run.options import EvaluationOptions, ReconstructOptions
from aarmvs.pipeline.run.presets import AUTO, PRESET_NAMES, PRESETS, TANKS_SIZES, preset_depth_options, preset_fusion_options
from aarmvs.cli.sfm import add_sfm_arguments, sfm_options_from_args

#: The flags ``--help`` lists first: what most runs set.
BASIC_FLAGS = ("--output", "--preset", "--roi", "--masks", "--max-size", "--ref-views", "--device", "--overwrite",
               "--quiet", "--config")
FUSION_FLAGS = {"confidence_threshold": Flag(("--confidence",))}
# ReconstructOptions fields set by other flags (--preset, --overwrite, --quiet) or not flags at all.
RUN_FIELDS_NOT_FLAGS = ("preset", "given", "overwrite", "show_progress")
EVALUATION_FLAGS = {
    "distance_fraction": Flag(("--eval-fraction",)),
    "distance": Flag(("--eval-distance",)),
    "plots": Flag(("--eval-plots",)),
}


def flat_value(options, name: str):
    """A field's value; for :class:`DepthOptions` one of its flat values (``max_size`` is the preparation's)."""
    return options.values()[name] if isinstance(options, DepthOptions) else getattr(options, name)


def preset_notes(variants: dict[str, list], flags: dict[str, Flag]) -> dict[str, str]:
    """Per field, what the presets give it: ``preset: dtu 512, tanks 512, ...`` (one value when all agree).

    ``variants``: per preset, its options in each variant (the tanks preset has one per ``--tanks-size``).
    """
    notes = {}
    first = next(iter(variants.values()))[0]
    names = first.value_names() if isinstance(first, DepthOptions) else [field.name for field in fields(first)]
    for field_name in names:
        show = flags.get(field_name, Flag()).show or show_value
        per_preset = {name: " or ".join(dict.fromkeys(show(flat_value(o, field_name)) for o in options))
                      for name, options in variants.items()}
        values = set(per_preset.values())
        if values == {show_value(None)}:
            continue
        if len(values) == 1:
            notes[field_name] = f"default: {values.pop()}"
        else:
            notes[field_name] = "preset " + ", ".join(f"{name}: {value}" for name, value in per_preset.items())
    return notes


def register(subparsers) -> None:
    parser = add_command(
        subparsers, "reconstruct", "depth maps, filtering and fusion of a scene (or of a folder of photos)",
        description="Reconstructs SCENE (MVSNet or BlendedMVS layout, or a folder holding only photos, which first "
        "goes through structure from motion with pycolmap) into OUT/fused.ply. Re-running resumes finished views. "
        "Under `torchrun --nproc-per-node K` the views are shared among K processes.",
        epilog=presets.preset_table(),
    )
    parser.add_argument("scene", help="scene folder, or a folder of photos")
    parser.add_argument("-o", "--output", required=True, help="output folder")
    parser.add_argument("--preset", choices=PRESET_NAMES, default=None,
                        help="settings to start from (default: the --config file's, else auto)")
    parser.add_argument("--config", type=Path, default=None,
                        help="settings of an earlier run (its settings.json) or a TOML file; flags override it")
    add_option_flags(parser, ReconstructOptions, base=ReconstructOptions(), skip=RUN_FIELDS_NOT_FLAGS,
                     flags={"roi": Flag(metavar="auto|none|FILE")})
    parser.add_argument("--tanks-size", choices=tuple(TANKS_SIZES), default="1024",
                        help="width of the tanks preset's input (the authors use 1024 or 960 per scene)")
    depth_variants = {name: [preset_depth_options(name, size) for size in (TANKS_SIZES if name == "tanks" else [""])]
                      for name in PRESETS}
    add_depth_arguments(parser, None, preset_notes(depth_variants, DEPTH_FLAGS))
    add_sfm_arguments(parser)
    fusion = parser.add_argument_group("filtering and fusion")
    fusion_variants = {name: [preset_fusion_options(name)] for name in PRESETS}
    add_option_flags(fusion, FusionOptions, notes=preset_notes(fusion_variants, FUSION_FLAGS), flags=FUSION_FLAGS)
    evaluation = parser.add_argument_group("evaluation")
    add_option_flags(evaluation, EvaluationOptions, base=EvaluationOptions(), flags=EVALUATION_FLAGS)
    group_first(parser, "basic options", BASIC_FLAGS, "other options")
    parser.set_defaults(func=run)


def options_from_args(args: argparse.Namespace) -> ReconstructOptions:
    """The effective ReconstructOptions: the preset, then every flag that was given."""
    from aarmvs.pipeline.run.config_file import read_config

    config = read_config(args.config) if args.config is not None else {"preset": None, "depth": {}, "fusion": {}}
    preset = args.preset or config["preset"] or AUTO
    if args.config is not None:
        check_config_values(args.config, preset, args.tanks_size, config)
    given = {"depth": {**config["depth"], **depth_overrides(args)},
             "fusion": {**config["fusion"], **given_options(args, FusionOptions)}}
    depth = presets.with_overrides(preset_depth_options(preset, args.tanks_size), given["depth"])
    fusion = presets.with_overrides(preset_fusion_options(preset), given["fusion"])
    run = {key: value for key, value in given_options(args, ReconstructOptions).items() if key not in RUN_FIELDS_NOT_FLAGS}
    return ReconstructOptions(preset=preset, depth=depth, fusion=fusion, given=given,
                              evaluation=EvaluationOptions(**given_options(args, EvaluationOptions)),
                              sfm=sfm_options_from_args(args, run.get("masks")), overwrite=args.overwrite,
                              show_progress=not args.quiet, **run)


def check_config_values(path, preset: str, tanks_size, config: dict) -> None:
    """Raises an error naming the ``--config`` file when its own values (over the preset) are impossible."""
    from aarmvs.errors import AarmvsError, file_error

    try:
        presets.with_overrides(preset_depth_options(preset, tanks_size), config["depth"]).validate()
        presets.with_overrides(preset_fusion_options(preset), config["fusion"]).validate()
    except AarmvsError as error:
        raise file_error(path, f"{error} (a value of this file)") from None


def run(args: argparse.Namespace) -> int:
    from aarmvs.pipeline.run.reconstruct import reconstruct

    summary = reconstruct(args.scene, args.output, options_from_args(args))
    if summary is not None:
        print(summary.describe())
    return 0
