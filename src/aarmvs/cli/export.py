"""``aarmvs export OUT --format colmap -o WORKSPACE``: a reconstruction for other tools."""

from __future__ import annotations

import argparse

from aarmvs.cli._common import add_command
from aarmvs.cli._options import add_option_flags, given_options
from aarmvs.export.options import ColmapExportOptions

FORMATS = ("colmap",)


def register(subparsers) -> None:
    parser = add_command(
        subparsers, "export", "hand a reconstruction to other tools (a COLMAP dense workspace)",
        description="Writes OUT as a COLMAP dense workspace: images/, sparse/ (cameras, images, points3D), "
        "stereo/depth_maps and normal_maps (*.geometric.bin), stereo/patch-match.cfg, fused.ply and fused.ply.vis. "
        "COLMAP's poisson_mesher and delaunay_mesher and OpenMVS's InterfaceCOLMAP read it.",
    )
    parser.add_argument("folder", metavar="OUT", help="output folder of `aarmvs reconstruct`")
    parser.add_argument("--format", choices=FORMATS, default="colmap", help="what to write")
    parser.add_argument("-o", "--output", required=True, metavar="WORKSPACE",
                        help="folder to write (replaced as a whole when the export succeeds)")
    add_option_flags(parser, ColmapExportOptions, base=ColmapExportOptions())
    alias = parser.add_argument("--unfiltered", dest="filtered", action="store_false", default=argparse.SUPPRESS,
                                help="the same as --no-filtered")
    alias.option_field = "ColmapExportOptions.filtered"
    parser.add_argument("--quiet", action="store_true", help="no progress output")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import time

    from aarmvs.export.colmap import PHOTOS_FILE, export_colmap
    from aarmvs.io.photo_names import mapping_line

    start = time.perf_counter()
    result = export_colmap(args.folder, args.output, ColmapExportOptions(**given_options(args, ColmapExportOptions)),
                           show_progress=not args.quiet)
    print(f"wrote {result.workspace}: COLMAP dense workspace of {result.images} images and {result.points:,} points "
          f"in {time.perf_counter() - start:.1f} s")
    if result.unseen_points:
        print(f"  {result.unseen_points:,} points agree with no exported depth map (empty visibility in fused.ply.vis)")
    if result.photos:
        print("  " + mapping_line(result.photos, str(result.workspace / PHOTOS_FILE), ".png"))
    print(f"  e.g. colmap delaunay_mesher --input_path {result.workspace} --output_path mesh.ply")
    return 0
