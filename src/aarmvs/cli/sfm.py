"""``aarmvs sfm``: a folder of photos to a calibrated MVSNet-layout scene (structure from motion)."""

from __future__ import annotations

import argparse
from pathlib import Path

from aarmvs.cli._common import add_command

# flag name (without --) -> SfmOptions field
SFM_FLAGS = {
    "camera_model": "camera_model",
    "single_camera": "single_camera",
    "sfm_max_image_size": "max_image_size",
    "sfm_max_features": "max_features",
    "matcher": "matcher",
    "sequential_overlap": "sequential_overlap",
    "vocab_tree": "vocab_tree",
    "sfm_gpu": "gpu",
    "num_sources": "num_sources",
}


def add_sfm_arguments(parser: argparse.ArgumentParser) -> None:
    """The SfmOptions flags shared by ``sfm`` and ``reconstruct`` (defaults: SfmOptions')."""
    from aarmvs.sfm.colmap import SfmOptions

    defaults = SfmOptions()
    group = parser.add_argument_group("structure from motion (a folder of photos)")
    group.add_argument("--camera-model", default=defaults.camera_model, help="COLMAP camera model before undistortion")
    group.add_argument("--single-camera", action=argparse.BooleanOptionalAction, default=defaults.single_camera,
                       help="one shared camera (intrinsics) when all photos have the same size")
    group.add_argument("--sfm-max-image-size", type=int, default=defaults.max_image_size,
                       help="longest side of the images SIFT sees")
    group.add_argument("--sfm-max-features", type=int, default=defaults.max_features, help="SIFT features per photo")
    group.add_argument("--matcher", choices=("exhaustive", "sequential", "vocabtree"), default=defaults.matcher,
                       help="every pair, neighbours in name order, or nearest by a vocabulary tree (--vocab-tree)")
    group.add_argument("--sequential-overlap", type=int, default=defaults.sequential_overlap,
                       help="photos after each one that the sequential matcher pairs it with")
    group.add_argument("--vocab-tree", type=Path, default=None, help="COLMAP vocabulary-tree file (--matcher vocabtree)")
    group.add_argument("--sfm-gpu", choices=("auto", "cpu", "cuda"), default=defaults.gpu,
                       help="CUDA SIFT and matching (auto: when pycolmap has CUDA)")
    group.add_argument("--num-sources", type=int, default=defaults.num_sources, help="source views per view in pair.txt")


def sfm_options_from_args(args: argparse.Namespace, masks: Path | None = None):
    """The SfmOptions of the parsed flags (``masks``: the mask folder for feature extraction)."""
    from aarmvs.sfm.colmap import SfmOptions

    return SfmOptions(**{field: getattr(args, flag) for flag, field in SFM_FLAGS.items()}, masks=masks)


def register(subparsers) -> None:
    parser = add_command(
        subparsers, "sfm", "structure from motion: a folder of photos to a calibrated scene (pycolmap)",
        description="Runs structure from motion with pycolmap on the photos in PHOTOS and writes SCENE: sparse/ (the "
        "undistorted COLMAP model), images/ (undistorted), cams/ (depth range per view from the sparse points), "
        "pair.txt, masks/ (with --masks) and sfm.json. A rerun with the same photos and options reuses SCENE.",
    )
    parser.add_argument("photos", type=Path, help="folder of photos")
    parser.add_argument("-o", "--output", type=Path, required=True, help="scene folder to write")
    parser.add_argument("--masks", type=Path, default=None,
                        help="masks for feature extraction, named like the photos (NAME.png or NAME): nonzero = keep")
    add_sfm_arguments(parser)
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.add_argument("--verbose", action="store_true", help="also COLMAP's own log")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from aarmvs.sfm.colmap import photo_masks, photos_to_scene

    masks = args.masks if args.masks is not None else photo_masks(args.photos)
    summary = photos_to_scene(args.photos, args.output, sfm_options_from_args(args, masks),
                              show_progress=not args.quiet, verbose=args.verbose)
    print(summary.describe())
    print(f"scene: {args.output}")
    return 0
