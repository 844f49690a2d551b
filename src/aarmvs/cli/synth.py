"""``aarmvs synth OUT``: render a synthetic DTU-like scene with exact ground truth."""

from __future__ import annotations

from aarmvs.cli._common import add_command, parse_size, show_size
from aarmvs.cli._options import Flag, add_option_flags, given_options
from aarmvs.synthetic.options import SynthOptions


def register(subparsers) -> None:
    p = add_command(
        subparsers,
        "synth",
        "render a synthetic table-top scene (MVSNet layout) with exact ground-truth depth and points",
    )
    p.add_argument("out", metavar="OUT", help="folder to create (must not exist or be empty)")
    add_option_flags(p, SynthOptions, base=SynthOptions(),
                     flags={"size": Flag(parse=parse_size, metavar="WxH", show=show_size)})
    p.add_argument("--overwrite", action="store_true", help="replace OUT if it exists and is not empty")
    p.set_defaults(func=run)


def run(args) -> int:
    import time

    from aarmvs.synthetic.scene import generate_scene

    options = SynthOptions(**given_options(args, SynthOptions))
    start = time.perf_counter()
    out = generate_scene(args.out, options=options, overwrite=args.overwrite)
    elapsed = time.perf_counter() - start
    width, height = options.size
    print(f"wrote {out}: {options.views} views {width}x{height} (seed {options.seed}) in {elapsed:.1f} s")
    print(f"  {out / 'images'}/%08d.png, {out / 'cams'}/%08d_cam.txt, {out / 'pair.txt'}")
    print(f"  ground truth: {out / 'gt'}/depth/%08d.pfm, mask/%08d.png, points.ply, scene.json")
    return 0
