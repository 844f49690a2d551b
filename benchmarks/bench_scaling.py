"""How the costs grow with the work: the depth sweep against pixels and hypotheses, filtering + fusion
against views, each point timed in a fresh process (its peak resident memory is the process's), with the
log-log slopes (1.0: linear).

1. Depth sweep (the fused engine, one thread, random weights and images, the rig of
   ``bench_inference.synthetic_inputs``): against the pixels (``--sizes``, at ``--depth-fixed``
   hypotheses) and against D (``--depths``, at ``--size-fixed``), N = ``--views``.
2. Filtering + fusion (``bench_fusion``'s analytic scene, exact depth maps, 10 sources per view, the
   default FusionOptions, torch's threads): against the views (``--view-counts``) at ``--fusion-size``,
   the maps written as PFM files first (not timed), then read as fusion asks for them and the points
   written to a PLY as they are made, as ``aarmvs reconstruct`` does (``--fusion-in-memory``: every map
   in dicts and the cloud returned in memory). Target: 49 views at 1600x1200 in <= 60 s and <= 4 GB.

    python benchmarks/bench_scaling.py                  # the default grid: a few minutes on 2 cores
    python benchmarks/bench_scaling.py --sizes 160x120 320x240 640x480 1280x960 --depths 32 64 128 256 \\
        --view-counts 10 25 49 100                      # the full grid
    python benchmarks/bench_scaling.py --skip-depth --view-counts 49   # the fusion target alone

Prints the CPU model and ISA, one ``key value`` line per point (seconds, peak MiB) and the slopes.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

from common import cpu_description, parse_size  # the sibling module (run from benchmarks/ or the repository)


def peak_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


# Children: one measurement each ----------------------------------------------------------------------
def depth_child(width: int, height: int, views: int, depths: int) -> dict:
    import torch

    from aarmvs.model.network import AARMVSNet
    from bench_inference import synthetic_inputs

    torch.set_num_threads(1)
    torch.manual_seed(0)
    model = AARMVSNet().eval()
    with torch.no_grad():
        model(*synthetic_inputs(32, 24, 2, 2))  # kernels loaded (or compiled) outside the timing
        images, projections, values = synthetic_inputs(width, height, views, depths)
        start = time.process_time()
        model(images, projections, values)
        seconds = time.process_time() - start
    return {"seconds": seconds, "peak_mib": peak_mib()}


def fusion_child(views: int, width: int, height: int, streamed: int = 1, engine: str = "auto") -> dict:
    """Fusion of ``views`` generated views; ``streamed``: depth and confidence read from PFM files as
    fusion asks for them and the points written to a PLY as they are made (as ``aarmvs reconstruct``
    does), else every map held in dicts and the cloud returned in memory; ``engine``: fuse_scene's."""
    import tempfile

    import numpy as np
    import torch

    from aarmvs.io.pfm import read_pfm, write_pfm
    from aarmvs.pipeline.fusion.fuse import FusionOptions, fuse_scene
    from bench_fusion import analytic_depth, nearest_pairs, rig

    cameras = rig(views, width, height)
    pairs = nearest_pairs(cameras)
    with tempfile.TemporaryDirectory() as folder:
        def depth_file(view: int) -> Path:
            return Path(folder) / f"{view:08d}_depth.pfm"

        def confidence_file(view: int) -> Path:
            return Path(folder) / f"{view:08d}_confidence.pfm"

        def grey(view: int) -> np.ndarray:
            return np.full((height, width, 3), 128, np.uint8)

        for view, camera in enumerate(cameras):
            write_pfm(depth_file(view), analytic_depth(camera))
            write_pfm(confidence_file(view), np.full((height, width), 0.9, np.float32))
        before = peak_mib()
        start, start_cpu = time.perf_counter(), time.process_time()
        ids = list(range(views))
        if streamed:
            from aarmvs.pipeline.fusion.views import LazyViews

            depths = LazyViews(ids, lambda v: torch.from_numpy(read_pfm(depth_file(v))))
            confidences = LazyViews(ids, lambda v: torch.from_numpy(read_pfm(confidence_file(v))))
            images = LazyViews(ids, grey)
        else:
            depths = {v: torch.from_numpy(read_pfm(depth_file(v))) for v in ids}
            confidences = {v: torch.from_numpy(read_pfm(confidence_file(v))) for v in ids}
            images = {v: grey(v) for v in ids}
        output = Path(folder) / "fused.ply" if streamed else None
        extra = {"output": output} if streamed else {}
        result = fuse_scene(depths, confidences, dict(enumerate(cameras)), images, pairs, FusionOptions(),
                            progress=False, engine=engine, **extra)
        seconds, cpu = time.perf_counter() - start, time.process_time() - start_cpu
    points = result.point_count if streamed else len(result.points)
    return {"seconds": seconds, "cpu_seconds": cpu, "peak_mib": peak_mib(), "inputs_peak_mib": before,
            "points": points}


def run_child(kind: str, *values: int | str) -> dict:
    done = subprocess.run([sys.executable, __file__, "--child", kind, *map(str, values)], capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(f"{kind} {values} failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.splitlines()[-1])


# The parent ------------------------------------------------------------------------------------------
def slope(xs: list[float], ys: list[float]) -> float:
    """Least-squares slope of log y against log x."""
    lx, ly = [math.log(x) for x in xs], [math.log(max(y, 1e-9)) for y in ys]
    mx, my = sum(lx) / len(lx), sum(ly) / len(ly)
    spread = sum((x - mx) ** 2 for x in lx)
    return sum((x - mx) * (y - my) for x, y in zip(lx, ly)) / spread if spread else float("nan")


def point_line(name: str, x: float, result: dict) -> str:
    extra = "".join(f" {key} {result[key]:.1f}" if isinstance(result[key], float) else f" {key} {result[key]}"
                    for key in ("cpu_seconds", "inputs_peak_mib", "points") if key in result)
    return f"{name}_{x:g} seconds {result['seconds']:.3f} peak_mib {result['peak_mib']:.0f}{extra}"


def measure(name: str, xs: list[float], child) -> list[dict]:
    """``child(x)`` for every x, each point's line printed as soon as it is measured, then the slopes."""
    results = []
    for x in xs:
        results.append(child(x))
        print(point_line(name, x, results[-1]), flush=True)
    if len(xs) > 1:
        print(f"{name}_slope_time {slope(xs, [r['seconds'] for r in results]):.2f} "
              f"{name}_slope_peak_memory {slope(xs, [r['peak_mib'] for r in results]):.2f}", flush=True)
    return results


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", type=parse_size, nargs="+", default=[(160, 120), (320, 240), (640, 480)],
                        help="depth-sweep input sizes WxH (pixels axis)")
    parser.add_argument("--depth-fixed", type=int, default=8, help="hypotheses D of the pixels axis")
    parser.add_argument("--depths", type=int, nargs="+", default=[32, 64, 128], help="hypotheses D (D axis)")
    parser.add_argument("--size-fixed", type=parse_size, default=(160, 120), help="input size of the D axis")
    parser.add_argument("--views", type=int, default=3, help="views N of the depth sweeps")
    parser.add_argument("--view-counts", type=int, nargs="+", default=[10, 25], help="views of the fusion axis")
    parser.add_argument("--fusion-size", type=parse_size, default=(1600, 1200), help="depth-map size of the fusion axis")
    parser.add_argument("--skip-depth", action="store_true", help="only the fusion axis")
    parser.add_argument("--skip-fusion", action="store_true", help="only the depth axes")
    parser.add_argument("--fusion-in-memory", action="store_true",
                        help="fusion with every map held in dicts and the cloud returned in memory (instead of maps "
                             "read as needed and points written as made, as aarmvs reconstruct does)")
    parser.add_argument("--fusion-engine", choices=("auto", "compiled", "eager"), default="auto",
                        help="fusion's engine (auto: the compiled CPU kernels on the CPU)")
    parser.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        kind, *values = args.child
        child = depth_child if kind == "depth" else fusion_child
        print(json.dumps(child(*(int(v) if v.isdigit() else v for v in values))))
        return
    print(cpu_description())
    print(f"load {os.getloadavg()[0]:.1f} (depth: process CPU seconds of one thread; fusion: wall seconds, "
          "and cpu_seconds: the process's CPU seconds, all threads)")
    if not args.skip_depth:
        sizes = {w * h: (w, h) for w, h in args.sizes}
        measure("depth_pixels", list(sizes), lambda pixels: run_child("depth", *sizes[pixels], args.views, args.depth_fixed))
        measure("depth_hypotheses", args.depths, lambda d: run_child("depth", *args.size_fixed, args.views, d))
    if not args.skip_fusion:
        streamed = 0 if args.fusion_in_memory else 1
        results = measure("fusion_views", args.view_counts,
                          lambda views: run_child("fusion", views, *args.fusion_size, streamed, args.fusion_engine))
        for views, result in zip(args.view_counts, results):
            if views == 49 and args.fusion_size == (1600, 1200):
                met = result["seconds"] <= 60 and result["peak_mib"] <= 4096
                print(f"TARGET fusion of 49 views at 1600x1200 <= 60 s and <= 4 GB: {result['seconds']:.1f} s, "
                      f"{result['peak_mib']:.0f} MiB ({'met' if met else 'NOT met'})")


if __name__ == "__main__":
    main()
