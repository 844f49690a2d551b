"""``aarmvs sfm``: a folder of photos to a calibrated MVSNet-layout scene (structure from motion)."""

from __future__ import annotations

import argparse
from pathlib import Path

from aarmvs.cli._common import add_command
from aarmvs.cli._options import Flag, add_option_flags, given_options
from aarmvs.sfm.options import SfmOptions

# Renamed where ``reconstruct`` has a flag of the same name for another stage.
SFM_FLAGS = {
    "max_image_size": Flag(("--sfm-max-image-size",)),
    "max_features": Flag(("--sfm-max-features",)),
    "gpu": Flag(("--sfm-gpu",)),
    "max_reprojection_error": Flag(("--sfm-max-reprojection-error",)),
}


def add_sfm_arguments(parser: argparse.ArgumentParser, with_masks: bool = False) -> None:
    """The SfmOptions flags shared by ``sfm`` and ``reconstruct`` (whose ``--masks`` serves both stages)."""
    group = parser.add_argument_group("structure from motion (a folder of photos)")
    add_option_flags(group, SfmOptions, base=SfmOptions(), flags=SFM_FLAGS, skip=() if with_masks else ("masks",))


def sfm_options_from_args(args: argparse.Namespace, masks: Path | None = None) -> SfmOptions:
    """The SfmOptions of the parsed flags (``masks``: the mask folder, where another flag gave it)."""
    values = given_options(args, SfmOptions)
    values.setdefault("masks", masks)
    return SfmOptions(**values)


def register(subparsers) -> None:
    parser = add_command(
        subparsers, "sfm", "structure from motion: a folder of photos to a calibrated scene (pycolmap)",
        description="Runs structure from motion with pycolmap on the photos in PHOTOS and writes SCENE: sparse/ (the "
        "undistorted COLMAP model), images/ (undistorted), cams/ (depth range per view from the sparse points), "
        "pair.txt, masks/ (with masks) and sfm.json. A rerun with the same photos and options reuses SCENE.",
    )
    parser.add_argument("photos", type=Path, help="folder of photos")
    parser.add_argument("-o", "--output", type=Path, required=True, help="scene folder to write")
    add_sfm_arguments(parser, with_masks=True)
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--verbose", action="store_true", help="also COLMAP's own log")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from aarmvs.sfm.colmap import photo_masks, photos_to_scene

    options = sfm_options_from_args(args)
    if options.masks is None:
        options.masks = photo_masks(args.photos)
    summary = photos_to_scene(args.photos, args.output, options, show_progress=not args.quiet, verbose=args.verbose)
    print(summary.describe())
    print(f"scene: {args.output}")
    return 0
