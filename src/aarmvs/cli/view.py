"""``aarmvs view OUT``: a local web viewer of a reconstruction or a scene."""

from __future__ import annotations

import argparse
import sys

from aarmvs.cli._common import add_command
from aarmvs.cli._options import Flag, add_option_flags, given_options
from aarmvs.view.options import ViewOptions


def register(subparsers) -> None:
    parser = add_command(
        subparsers, "view", "a browser viewer of a reconstruction (or a scene): cloud, cameras, depth maps",
        description="Serves a web page showing OUT's fused cloud (or a scene's gt/points.ply), every camera as a "
        "frustum textured with its image, the selected camera's depth and confidence maps, and the evaluation's "
        "error-coloured clouds. Prints the URL; Ctrl-C stops it.",
    )
    parser.add_argument("folder", metavar="OUT", help="output folder of `aarmvs reconstruct`, or a scene folder")
    add_option_flags(parser, ViewOptions, base=ViewOptions(), flags={"host": Flag(metavar="ADDRESS")})
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from aarmvs.view.server import open_viewer, serve_until_interrupted

    options = ViewOptions(**given_options(args, ViewOptions))
    viewer = open_viewer(args.folder, options)
    if viewer.reconstruction.absent_line():
        print(viewer.reconstruction.absent_line(), flush=True)
    if viewer.warning:
        print(f"aarmvs view: warning: {viewer.warning}", file=sys.stderr, flush=True)
    try:  # a Ctrl-C right after the URL, before serving begins, stops the viewer the same way
        print(f"viewer of {args.folder}: {viewer.url}  ({len(viewer.views)} cameras, {viewer.total_points:,} points; "
              f"listening on {viewer.binding.described(viewer.server.get_port())})", flush=True)
        print("open it in a browser; Ctrl-C stops the viewer", flush=True)
        serve_until_interrupted(viewer)
    except KeyboardInterrupt:
        viewer.stop()
    print("viewer stopped", flush=True)
    return 0
