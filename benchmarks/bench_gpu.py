"""GPU inference: time per view and peak GPU memory at the paper's setting (issue 7).

The paper reports 4.25 GB of GPU memory for 800x600 (actually 800x592/600), N=7, D=512 hypotheses
per view. This script measures, per precision (fp32 and bf16 autocast), the depth sweep of one
reference view from precomputed features (as the pipeline runs it, features cached per scene) and,
separately, the feature extraction of the N images; peak memory is
``torch.cuda.max_memory_allocated`` over the whole forward (features + sweep), counted from zero.

``--compile`` wraps the per-hypothesis step with ``torch.compile`` (``--compile-mode
reduce-overhead`` adds CUDA graphs); the first view then includes compilation, so ``--repeats 2``
reports the best (the warm) run.

    python benchmarks/bench_gpu.py                                  # cuda, 800x600, N=7, D=512
    python benchmarks/bench_gpu.py --compile --engine reference
    python benchmarks/bench_gpu.py --device cpu --size 64x48 --views 3 --depths 4   # proves it runs
"""

from __future__ import annotations

import argparse
import functools
import time

import torch

from aarmvs.model.inference import InferenceSettings
from common import parse_size
from bench_inference import synthetic_inputs  # the sibling script (run from benchmarks/ or the repo)

PAPER_MEMORY_GB = 4.25


def synchronize(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def rig(width: int, height: int, views: int, depths: int, device: torch.device):
    """The CPU benchmark's random images and camera rig (the speed depends on neither), on ``device``."""
    torch.manual_seed(0)
    images, projections, depth_values = synthetic_inputs(width, height, views, depths)
    return images.to(device), projections.to(device), depth_values.to(device)


def load_model(spec: str, device: torch.device):
    from aarmvs.model.network import AARMVSNet
    from aarmvs.model.weights import load_network

    if spec == "random":
        torch.manual_seed(0)
        return AARMVSNet().to(device).eval(), "random weights"
    return load_network(spec, device=str(device)).eval(), f"weights {spec}"


def measure(model, images, projections, depth_values, precision: str, settings: InferenceSettings, repeats: int) -> dict:
    """Best-of-``repeats`` times of features and sweep, and the peak memory of one whole forward."""
    device = images.device
    autocast = functools.partial(torch.autocast, device.type, dtype=torch.bfloat16, enabled=precision == "bf16")
    feature_times, sweep_times = [], []
    peak = None
    for _ in range(repeats):
        if device.type == "cuda":
            torch.cuda.empty_cache()
            torch.cuda.reset_peak_memory_stats(device)
        with torch.no_grad(), autocast():
            synchronize(device)
            start = time.perf_counter()
            features = model.extract_features(images)
            synchronize(device)
            middle = time.perf_counter()
            result = model.infer_from_features(features, projections, depth_values, settings)
            synchronize(device)
            end = time.perf_counter()
        feature_times.append(middle - start)
        sweep_times.append(end - middle)
        if device.type == "cuda":
            peak = torch.cuda.max_memory_allocated(device)
        del features
    confidence = result["confidence"].float()
    return {
        "features_s": min(feature_times),
        "sweep_s": min(sweep_times),
        "per_hypothesis_ms": 1e3 * min(sweep_times) / depth_values.shape[1],
        "peak_gb": None if peak is None else peak / 1e9,
        "mean_confidence": float(confidence.mean()),
        "index": result["index"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--device", default="cuda", help="torch device (cpu only to prove the script runs)")
    parser.add_argument("--size", type=parse_size, default=(800, 600), help="WxH (multiples of 4)")
    parser.add_argument("--views", type=int, default=7, help="views N (reference + N-1 sources)")
    parser.add_argument("--depths", type=int, default=512, help="hypotheses D per view")
    parser.add_argument("--precisions", nargs="+", default=["fp32", "bf16"], choices=["fp32", "bf16"],
                        help="precisions measured")
    parser.add_argument("--engine", default="auto", choices=["auto", "fused", "reference"], help="inference engine")
    parser.add_argument("--compile", action="store_true", help="torch.compile the per-hypothesis step")
    parser.add_argument("--compile-mode", default="default",
                        choices=["default", "reduce-overhead", "max-autotune-no-cudagraphs"],
                        help="torch.compile mode (reduce-overhead uses CUDA graphs)")
    parser.add_argument("--repeats", type=int, default=2, help="runs per precision (best time is kept)")
    parser.add_argument("--weights", default="dtu", help="load_network spec, or 'random'")
    parser.add_argument("--threads", type=int, default=0, help="CPU threads for torch (0: torch's default)")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)

    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise SystemExit("CUDA is not available; pass --device cpu (with a small --size) to check the script")
    model, weights = load_model(args.weights, device)
    compiler = None
    if args.compile:
        from torch import _dynamo

        # The step calls five ConvLSTM cells of three sizes (and breaks its graph at out= writes into
        # buffer views): allow a specialisation per cell instead of falling back to eager.
        for name in ("recompile_limit", "cache_size_limit"):
            if hasattr(_dynamo.config, name):
                setattr(_dynamo.config, name, max(64, getattr(_dynamo.config, name)))
        compiler = functools.partial(torch.compile, dynamic=False, mode=args.compile_mode)
    width, height = args.size
    images, projections, depth_values = rig(width, height, args.views, args.depths, device)
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else f"cpu ({torch.get_num_threads()} threads)"
    print(f"device {name}, torch {torch.__version__}, {weights}, {width}x{height}, N={args.views}, D={args.depths}, "
          f"engine {args.engine}, compile {args.compile_mode if args.compile else 'off'}")
    results = {}
    for precision in args.precisions:
        settings = InferenceSettings(engine=args.engine, compiler=compiler,
                                     dtype=torch.bfloat16 if precision == "bf16" else torch.float32)
        results[precision] = result = measure(model, images, projections, depth_values, precision, settings, args.repeats)
        memory = "n/a (cpu)" if result["peak_gb"] is None else (
            f"{result['peak_gb']:.2f} GB ({result['peak_gb'] / PAPER_MEMORY_GB:.0%} of the paper's {PAPER_MEMORY_GB} GB)"
        )
        print(f"{precision}: features of {args.views} images {result['features_s']:.3f} s, sweep {result['sweep_s']:.3f} s "
              f"({result['per_hypothesis_ms']:.2f} ms per hypothesis), peak memory {memory}")
    if {"fp32", "bf16"} <= results.keys():
        agreement = float(((results["fp32"]["index"] - results["bf16"]["index"]).abs() <= 1).float().mean())
        print(f"bf16 speed-up of the sweep {results['fp32']['sweep_s'] / results['bf16']['sweep_s']:.2f}x, "
              f"winner within one hypothesis of fp32 on {agreement:.2%} of pixels (random images)")


if __name__ == "__main__":
    main()
