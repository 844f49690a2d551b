"""``aarmvs demo`` (what ``make demo`` runs): two small reconstructions end to end.

1. A generated synthetic scene (7 views, 640x512, exact ground truth) reconstructed with the DTU
   weights at a 160x128 network input: prints the points, precision and recall at 1% of the median
   depth, and where the PLY and previews are.
2. Where ``../shared/data`` is present, real DTU scan 24 (8 views at 160x120): points and the share of
   the object masks that the fused points cover.

Both use the ``fast`` preset with smaller inputs so the whole demo takes a few minutes on two CPU
cores. Re-running resumes finished work.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from aarmvs.cli._common import add_command
from aarmvs.shared import shared_folder


def register(subparsers) -> None:
    parser = add_command(subparsers, "demo", "reconstruct a generated scene (and DTU scan 24 when present) end to end",
                         description=__doc__)
    parser.add_argument("-o", "--output", default="demo_output", help="output folder")
    parser.add_argument("--weights", default="dtu", help="'dtu' (found locally or downloaded) or a checkpoint path")
    parser.add_argument("--data", type=Path, default=shared_folder("data"), help="folder holding dtu_scan24_mvsnet and dtu_scan24")
    parser.add_argument("--no-dtu", action="store_true", help="only the synthetic scene")
    parser.add_argument("--device", choices=("auto", "cpu", "cuda"), default="auto", help="where the network runs")
    parser.add_argument("--quiet", action="store_true", help="no progress bars")
    parser.set_defaults(func=run)


def synthetic_demo(output: Path, weights: str, args: argparse.Namespace):
    """Generates (once) and reconstructs the synthetic scene; returns its summary."""
    from aarmvs.pipeline.run.demo import SYNTHETIC, SYNTHETIC_INPUT, demo_options
    from aarmvs.pipeline.run.reconstruct import reconstruct
    from aarmvs.synthetic.scene import generate_scene

    scene = output / "synthetic_scene"
    if not (scene / "gt" / "points.ply").is_file():
        print(f"generating a synthetic scene ({SYNTHETIC['views']} views, {SYNTHETIC['size'][0]}x{SYNTHETIC['size'][1]})")
        generate_scene(scene, overwrite=True, **SYNTHETIC)
    options = demo_options(weights, SYNTHETIC_INPUT, args.device, args.quiet)
    return reconstruct(scene, output / "synthetic", options)


def dtu_demo(output: Path, weights: str, args: argparse.Namespace):
    """Reconstructs eight views of DTU scan 24; returns the summary and the mask coverage per view."""
    from aarmvs.pipeline.run.demo import DTU_INPUT, DTU_VIEWS, demo_options, dtu_mask_coverage
    from aarmvs.pipeline.run.reconstruct import reconstruct

    options = demo_options(weights, DTU_INPUT, args.device, args.quiet, ref_views=DTU_VIEWS)
    summary = reconstruct(args.data / "dtu_scan24_mvsnet", output / "dtu_scan24", options)
    coverage = dtu_mask_coverage(summary.output, args.data / "dtu_scan24" / "mask", DTU_VIEWS, options.depth)
    return summary, coverage


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from aarmvs.io.manifest import check_output_folder, write_manifest
    from aarmvs.model.weights import load_network, resolve_weights

    output = Path(args.output)
    check_output_folder(output, "demo", inputs=[args.data])
    weights = resolve_weights(args.weights)
    load_network(weights)  # bad weights stop the demo now, not after the scene is generated
    output.mkdir(parents=True, exist_ok=True)
    write_manifest(output, "demo")
    summary = synthetic_demo(output, weights, args)
    print("== synthetic scene ==")
    print(summary.describe())
    if args.no_dtu:
        return 0
    if not (args.data / "dtu_scan24_mvsnet").is_dir():
        print(f"DTU scan 24 skipped: {args.data / 'dtu_scan24_mvsnet'} not found")
        return 0
    dtu_summary, coverage = dtu_demo(output, weights, args)
    print("== DTU scan 24 ==")
    print(dtu_summary.describe())
    if coverage:
        print(f"object mask coverage: mean {100 * np.mean(list(coverage.values())):.1f}% over {len(coverage)} views")
    return 0
