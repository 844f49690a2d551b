"""``aarmvs import``: convert a calibrated scene (IDR/NeuS, Middlebury, COLMAP) to the MVSNet layout."""

from __future__ import annotations

import argparse
from pathlib import Path

from aarmvs.cli._common import add_command
from aarmvs.cli._options import add_option_flags, given_options
from aarmvs.io.importers.options import ImportOptions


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
    add_option_flags(p, ImportOptions, base=ImportOptions())
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from aarmvs.io.importers.convert import import_scene

    scene = import_scene(args.src, args.output, ImportOptions(**given_options(args, ImportOptions)))
    paired = sum(1 for sources in scene.pairs.values() if sources)
    print(f"imported {len(scene.views)} views ({paired} with source views) into {args.output}")
    return 0
