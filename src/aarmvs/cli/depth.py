"""``aarmvs depth``: depth and confidence maps of a scene's reference views."""

from __future__ import annotations

import argparse

from aarmvs.cli._common import add_command, parse_id_list, parse_size


def add_depth_arguments(parser: argparse.ArgumentParser, options=None) -> None:
    """The network options shared by ``depth`` and ``reconstruct``.

    ``options``: a DepthOptions whose values are the defaults; None (``reconstruct``) leaves every
    default None, meaning "the preset's value".
    """
    from dataclasses import fields
    from types import SimpleNamespace

    from aarmvs.pipeline.depth.predict import DepthOptions

    group = parser.add_argument_group("depth maps")
    defaults = options if options is not None else SimpleNamespace(**{f.name: None for f in fields(DepthOptions)})
    group.add_argument("--weights", default=defaults.weights, help="released weights 'dtu' or 'blended', or a checkpoint path")
    group.add_argument("--num-views", type=int, default=defaults.num_views, help="views per reference (reference + N-1 sources of pair.txt)")
    group.add_argument("--num-depths", type=int, default=defaults.num_depths, help="depth hypotheses D")
    group.add_argument("--interval-scale", type=float, default=defaults.interval_scale, help="multiplies the cam file's depth interval")
    group.add_argument("--inverse-depth", action=argparse.BooleanOptionalAction, default=defaults.inverse_depth,
                       help="hypotheses uniform in inverse depth between the cam file's depth min and max")
    size = defaults.max_size
    group.add_argument("--max-size", type=parse_size, default=f"{size[0]}x{size[1]}" if size else None, metavar="WxH",
                       help="the input is resized by one scale to fit in WxH")
    group.add_argument("--fit", choices=("crop", "pad"), default=defaults.fit,
                       help="centre-crop the resized image to a multiple of 8, or pad it to WxH")
    group.add_argument("--resize-convention", choices=("mvsnet", "exact"), default=defaults.resize_convention,
                       help="intrinsics on resize: 'mvsnet' scales fx,fy,cx,cy by s (the authors; the released weights), "
                            "'exact' maps u -> s(u+0.5)-0.5")
    group.add_argument("--refine", choices=("none", "parabola", "window"), default=defaults.refine,
                       help="sub-hypothesis depth from the winner's neighbours: a parabola through their "
                            "log-probabilities, their expectation, or none (the authors' winner-take-all)")
    group.add_argument("--ref-views", type=parse_id_list, default=None, metavar="IDS",
                       help="reference views to compute, e.g. 0,24 or 0-9 (None: every view of pair.txt)")
    group.add_argument("--dtype", choices=("fp32", "bf16"), default=defaults.dtype, help="network precision")
    group.add_argument("--device", choices=("auto", "cpu", "cuda"), default=defaults.device, help="where the network runs")
    group.add_argument("--feature-cache-mb", type=int, default=defaults.feature_cache_mb,
                       help="memory for per-image features reused across reference views")
    group.add_argument("--overwrite", action="store_true", help="recompute views that are already finished")
    group.add_argument("--quiet", action="store_true", help="no progress bars")
    if options is None:
        group.description = "each value defaults to the --preset's (shown as None)"


DEPTH_FIELDS = ("weights", "num_views", "num_depths", "interval_scale", "inverse_depth", "max_size", "fit",
                "resize_convention", "ref_views", "dtype", "device", "feature_cache_mb", "refine")


def depth_overrides(args: argparse.Namespace) -> dict:
    """The DepthOptions fields from the command line (None where not given and no default)."""
    values = {name: getattr(args, name) for name in DEPTH_FIELDS}
    if values["max_size"] is not None:
        values["max_size"] = tuple(values["max_size"])
    return values


def register(subparsers) -> None:
    from aarmvs.pipeline.depth.predict import DepthOptions

    parser = add_command(
        subparsers, "depth", "depth and confidence maps (PFM + PNG previews) of a scene's reference views",
        description="Runs AA-RMVSNet on an MVSNet-layout scene (images/, cams/, pair.txt). Writes OUT/depth/%08d.pfm, "
        "OUT/confidence/%08d.pfm, PNG previews, and the cameras and images at the network resolution.",
    )
    parser.add_argument("scene", help="scene folder (MVSNet or BlendedMVS layout)")
    parser.add_argument("-o", "--output", required=True, help="output folder")
    add_depth_arguments(parser, DepthOptions(device="auto"))
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from aarmvs.pipeline.depth.predict import DepthOptions, run_depth

    options = DepthOptions(**depth_overrides(args))
    result = run_depth(args.scene, args.output, options, overwrite=args.overwrite, show_progress=not args.quiet)
    seconds = sum(item.seconds for item in result.results)
    print(f"depth maps: {result.computed} computed ({seconds:.1f} s), {result.skipped} already finished; "
          f"in {args.output}/depth and {args.output}/depth_png")
    return 0
