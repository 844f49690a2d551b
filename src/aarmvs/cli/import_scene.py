"""``aarmvs import``: convert a calibrated scene (IDR/NeuS, Middlebury, COLMAP) to the MVSNet layout."""

from __future__ import annotations

import argparse
from pathlib import Path

from aarmvs.cli._common import add_command


def register(subparsers) -> None:
    p = add_command(
        subparsers,
        "import",
        "convert an IDR/NeuS, Middlebury or COLMAP scene to the MVSNet layout (images/, cams/, pair.txt)",
        description=(
            "Convert a calibrated scene to the MVSNet layout read by every other command.\n"
            "Depth ranges: --depth-min with --depth-interval or --depth-max; otherwise from the\n"
            "source (IDR scale_mat sphere, Middlebury README bounding box, COLMAP sparse points).\n"
            "View selection: --pairs FILE, otherwise computed from camera geometry (MVSNet's\n"
            "triangulation-angle score)."
        ),
    )
    p.add_argument("src", type=Path, help="scene folder (or its cameras_sphere.npz / *_par.txt)")
    p.add_argument("-o", "--output", type=Path, required=True, help="output folder (MVSNet layout)")
    p.add_argument("--format", choices=("auto", "idr", "middlebury", "colmap"), default="auto",
                   help="source format; auto detects it")  # fmt: skip
    p.add_argument("--pairs", type=Path, default=None, help="pair.txt to use instead of computed view selection")
    p.add_argument("--images", type=Path, default=None, help="image folder, if not where the format expects it")
    p.add_argument("--depth-min", type=float, default=None, help="nearest depth for every view")
    p.add_argument("--depth-interval", type=float, default=None, help="depth step (with --depth-min)")
    p.add_argument("--depth-max", type=float, default=None, help="farthest depth (with --depth-min)")
    p.add_argument("--num-depth", type=int, default=None, help="depth planes to write (computed ranges: 192)")
    p.add_argument("--depth-margin", type=float, default=None,
                   help="widening of computed ranges (None: 0.05 for volumes, 0.2 for sparse points)")  # fmt: skip
    p.add_argument("--num-sources", type=int, default=10, help="source views per view in computed pairs")
    p.add_argument("--overwrite", action="store_true",
                   help="replace a non-empty output folder (its old contents go only once the new scene is complete)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from aarmvs.io.importers import import_scene
    from aarmvs.io.importers.common import ImportOptions

    options = ImportOptions(
        format=args.format,
        pairs=args.pairs,
        depth_min=args.depth_min,
        depth_interval=args.depth_interval,
        depth_max=args.depth_max,
        num_depth=args.num_depth,
        depth_margin=args.depth_margin,
        num_sources=args.num_sources,
        images=args.images,
        overwrite=args.overwrite,
    ).validate()
    scene = import_scene(args.src, args.output, options)
    paired = sum(1 for sources in scene.pairs.values() if sources)
    print(f"imported {len(scene.views)} views ({paired} with source views) into {args.output}")
    return 0
