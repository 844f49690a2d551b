"""``aarmvs depth``: depth and confidence maps of a scene's reference views."""

from __future__ import annotations

import argparse
from dataclasses import fields

from aarmvs.cli._common import add_command, parse_id_list, parse_size, parse_workers, show_size
from aarmvs.cli._options import Flag, add_option_flags, given_options
from aarmvs.pipeline.depth.options import PREPARE_VALUES, DepthOptions, PrepareOptions


# The fields whose flags parse a text of their own.
DEPTH_FLAGS = {
    "max_size": Flag(parse=parse_size, metavar="WxH", show=show_size),
    "ref_views": Flag(parse=parse_id_list, metavar="IDS"),
    "weights": Flag(metavar="NAME|PATH"),
    "device": Flag(metavar="DEVICE"),
    "workers": Flag(parse=parse_workers, metavar="N|auto"),
}


def add_depth_arguments(parser: argparse.ArgumentParser, base: DepthOptions | None = None,
                        notes: dict[str, str] | None = None) -> None:
    """The network options shared by ``depth`` and ``reconstruct``, and ``--overwrite``, ``--quiet``.

    ``base``: the options whose values are the defaults; None (``reconstruct``) leaves a flag that is
    not given out of the parsed arguments, and ``notes`` say what the preset gives instead.
    """
    group = parser.add_argument_group("depth maps")
    add_option_flags(group, DepthOptions, base=base, notes=notes, flags=DEPTH_FLAGS)
    not_settings = tuple(f.name for f in fields(PrepareOptions) if f.name not in PREPARE_VALUES)
    add_option_flags(group, PrepareOptions, base=None if base is None else base.prepare, notes=notes, flags=DEPTH_FLAGS,
                     skip=not_settings)
    group.add_argument("--overwrite", action="store_true", help="recompute views that are already finished")
    group.add_argument("--quiet", action="store_true", help="no progress bars")


def depth_overrides(args: argparse.Namespace) -> dict:
    """The flat DepthOptions values (:meth:`DepthOptions.value_names`) given on the command line (all of
    them where the flags have defaults)."""
    prepare = {name: value for name, value in given_options(args, PrepareOptions).items() if name in PREPARE_VALUES}
    return {**given_options(args, DepthOptions), **prepare}


def register(subparsers) -> None:
    parser = add_command(
        subparsers, "depth", "depth and confidence maps (PFM + PNG previews) of a scene's reference views",
        description="Runs AA-RMVSNet on an MVSNet-layout scene (images/, cams/, pair.txt). Writes OUT/depth/%08d.pfm, "
        "OUT/confidence/%08d.pfm, PNG previews, and the cameras and images at the network resolution.",
    )
    parser.add_argument("scene", help="scene folder (MVSNet or BlendedMVS layout)")
    parser.add_argument("-o", "--output", required=True, help="output folder")
    add_depth_arguments(parser, DepthOptions())
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from aarmvs.model.weight_files import weights_file

    options = DepthOptions.from_values(depth_overrides(args))
    weights_file(options.weights)  # missing or wrong weights are refused before torch loads
    from aarmvs.pipeline.depth.predict import run_depth

    result = run_depth(args.scene, args.output, options, overwrite=args.overwrite, show_progress=not args.quiet)
    print(f"depth maps: {result.computed} computed ({result.seconds:.1f} s), {result.skipped} already finished; "
          f"in {args.output}/depth and {args.output}/depth_png")
    for reason, count in result.recomputed.items():
        print(f"  recomputed because {reason}: {count}")
    if result.computed:
        print(f"workers: {result.workers}, peak memory per worker {max(result.peak_bytes, default=0) / 2**20:.0f} MiB")
    return 0
