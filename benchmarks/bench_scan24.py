"""DTU scan 24, all 49 views at ~400x300: time and object-mask coverage of the fused points.

    .venv/bin/python benchmarks/bench_scan24.py [--size 400x300] [--num-depths 96] [--interval-scale S|none]
        [--views 0-48] [-o OUT]

Reconstructs ``../shared/data/dtu_scan24_mvsnet`` with the DTU weights (``fast`` preset at the given
size), projects the fused points into every view at the network resolution and reports, per view and
on average, the share of the object mask pixels (``../shared/data/dtu_scan24/mask/%03d.png``) they
cover. The target is a mean coverage >= 80%. Prints one JSON object and writes it to OUT/bench.json.
Too slow for CI on two CPU cores (see docs/pipeline.md for the recorded time); the demo and
tests/pipeline/run/test_demo.py run a smaller version.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from aarmvs.model.weights import resolve_weights
from aarmvs.pipeline.run.demo import demo_options, dtu_mask_coverage
from aarmvs.pipeline.run.presets import with_overrides
from aarmvs.pipeline.run.reconstruct import reconstruct
from aarmvs.shared import shared_folder
from common import machine_line, parse_ids, parse_size


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", type=parse_size, default="400x300", help="network input limit WxH")
    parser.add_argument("--num-depths", type=int, default=96, help="hypotheses D")
    parser.add_argument("--interval-scale", type=lambda v: None if v == "none" else float(v), default=2.0,
                        help="interval scale (DTU: 425 + k*2.5*S); none: D hypotheses over the preset's 425-936 mm")
    parser.add_argument("--views", type=parse_ids, default="0-48", help="reference views")
    parser.add_argument("--device", default="auto", help="cpu, cuda or auto")
    parser.add_argument("-o", "--output", type=Path, default=Path("bench_output/scan24"), help="output folder")
    args = parser.parse_args()

    data = shared_folder("data")
    options = demo_options(resolve_weights("dtu"), tuple(args.size), args.device, quiet=False, ref_views=args.views)
    options.depth = with_overrides(options.depth, dict(num_depths=args.num_depths, interval_scale=args.interval_scale))
    start = time.perf_counter()
    summary = reconstruct(data / "dtu_scan24_mvsnet", args.output, options)
    seconds = time.perf_counter() - start
    coverage = dtu_mask_coverage(summary.output, data / "dtu_scan24" / "mask", args.views, options.depth)
    result = {
        "views": len(args.views), "size": list(args.size), "num_depths": args.num_depths,
        "interval_scale": args.interval_scale, "points": summary.points, "seconds": round(seconds, 1),
        "stage_seconds": {k: round(v, 1) for k, v in summary.seconds.items()},
        "computed_views": summary.computed,
        "mean_mask_coverage": float(np.mean(list(coverage.values()))),
        "min_mask_coverage": float(np.min(list(coverage.values()))),
        "per_view_coverage": {str(k): round(v, 4) for k, v in coverage.items()},
        "machine": machine_line(torch.get_num_threads()),
    }
    args.output.mkdir(parents=True, exist_ok=True)
    (args.output / "bench.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
