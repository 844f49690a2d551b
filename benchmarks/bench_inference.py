"""Inference speed of the fused engine against the machine's own convolution speed.

Measured as ratios within one run (the machine may be shared; every timing is the best of
``--repeats`` runs, the plain-convolution baseline is re-measured beside each network run):

1. fp32 FLOP efficiency: the depth sweep of one reference view (``--size``, ``--views``, ``--depths``;
   the released v2 weights on DTU scan 24 from ``../shared/reference/scan24_small.npz`` when present,
   else random weights and inputs), FLOPs counted with ``torch.utils.flop_counter.FlopCounterMode``
   on the reference engine, divided by its time, against a plain 3x3 convolution 48->64 at the same
   size (fp32, channels-last). Target >= 0.50 native, >= 0.45 under ISA limits (``--isa-limits``).
2. bf16 speed-up (autocast) over fp32 on the same inputs; target: the bf16 sweep's rate in fp32
   FLOPs at least the plain fp32 convolution's (``fp32_efficiency * bf16_speedup >= 1``), with the
   share of pixels whose winner is within one hypothesis of fp32 (target >= 99%) and the confidence
   difference on those pixels. Also timed: the fused engine with eager element-wise operations instead
   of the compiled kernels (``--reference-depths`` hypotheses), and the kernels' first-run compile time.
   Also timed: the convolutions of one hypothesis alone (the five ConvLSTM cells, N-1 reweighting
   convolutions, the two transposed convolutions and the score convolution, on random inputs of the
   engine's shapes and layout, in fp32 and bf16). No engine can be faster than its convolutions, so
   their FLOP rate bounds the fp32 efficiency and the bf16 speed-up any implementation of the
   network can reach with these convolution kernels.
   Also timed: the module-by-module reference engine on ``--reference-depths`` hypotheses (the
   implementation before the fused engine). Timings use process CPU time with one thread (see
   :func:`clock`), wall time otherwise.
3. Peak resident memory of the whole process at ``--memory-size``, ``--memory-views`` for two
   hypothesis counts, each in a fresh subprocess (target: within 5% of each other, < 1.5 GB fp32).

    python benchmarks/bench_inference.py                      # all three, threads = torch default
    python benchmarks/bench_inference.py --threads 1 --depths 32 --skip-memory
    python benchmarks/bench_inference.py --threads 1 --skip-memory --isa-limits avx2 avx512   # + ISA-limited runs
"""

from __future__ import annotations

import argparse
from pathlib import Path
import json
import os
import subprocess
import sys
import time

import numpy as np
import torch
import torch.nn.functional as F

import common
from aarmvs.model.engines.kernel_compile import usable_cores
from aarmvs.model.inference import InferenceSettings
from aarmvs.shared import shared_folder
from common import ISA_LIMITS, cpu_description, parse_size

REFERENCE = shared_folder("reference") / "scan24_small.npz"


def best_time(function, repeats: int) -> float:
    """Best time of ``repeats`` calls (seconds), see :func:`clock`."""
    return common.best_time(function, repeats, clock)


def clock() -> float:
    """Process CPU time with one torch thread, else wall time.

    On a shared machine a single-threaded run's CPU time is the time it computed, not the time it
    waited for a core; the wall time is reported beside it. With several threads CPU time adds up
    over the threads (and spinning), so wall time is the only honest measure there.
    """
    return time.process_time() if torch.get_num_threads() == 1 else time.perf_counter()


def conv_baseline(width: int, height: int, repeats: int, dtype: torch.dtype = torch.float32) -> float:
    """FLOP rate (FLOP/s) of a plain 3x3 convolution 48 -> 64 channels, channels-last, no autograd."""
    generator = torch.Generator().manual_seed(0)
    x = torch.randn(1, 48, height, width, generator=generator).to(dtype).contiguous(memory_format=torch.channels_last)
    weight = torch.randn(64, 48, 3, 3, generator=generator).to(dtype).contiguous(memory_format=torch.channels_last)
    bias = torch.randn(64, generator=generator).to(dtype)
    flops = 2 * 48 * 64 * 9 * width * height
    with torch.no_grad():
        F.conv2d(x, weight, bias, padding=1)
        seconds = best_time(lambda: F.conv2d(x, weight, bias, padding=1), max(5, 3 * repeats))
    return flops / seconds


def load_inputs(args: argparse.Namespace):
    """``(network, images, projections, depth_values, source)``; scan 24 with the DTU weights if present."""
    from aarmvs.model.network import AARMVSNet
    from aarmvs.model.weights import load_network

    width, height = args.size
    if REFERENCE.is_file() and args.size == (320, 240) and args.views == 5:
        reference = np.load(REFERENCE)
        view = "00000010"
        images = torch.from_numpy(reference[f"imgs_{view}"])[None]
        projections = torch.from_numpy(reference[f"proj_{view}"])[None]
        hypotheses = torch.from_numpy(reference[f"depth_values_{view}"])
        if args.depths != hypotheses.numel():
            hypotheses = torch.linspace(float(hypotheses[0]), float(hypotheses[-1]), args.depths)
        try:
            network = load_network(args.weights)
            return network.eval(), images, projections, hypotheses[None], f"DTU scan 24 view 10, weights {args.weights}"
        except Exception as error:  # noqa: BLE001 - fall back to random weights, say so
            print(f"(weights unavailable: {error}; random weights)")
            torch.manual_seed(0)
            return AARMVSNet().eval(), images, projections, hypotheses[None], "DTU scan 24 view 10, random weights"
    torch.manual_seed(0)
    images, projections, hypotheses = synthetic_inputs(width, height, args.views, args.depths)
    return AARMVSNet().eval(), images, projections, hypotheses, "random images, random weights"


def synthetic_inputs(width: int, height: int, views: int, depths: int):
    """Random images and a rig of cameras translated along x looking at depths 2..6."""
    images = torch.randn(1, views, 3, height, width)
    projections = torch.eye(4).repeat(1, views, 1, 1)
    intrinsics = torch.tensor([[0.8 * width, 0, width / 2], [0, 0.8 * width, height / 2], [0, 0, 1.0]])
    for view in range(views):
        extrinsic = torch.eye(4)
        extrinsic[0, 3] = -0.1 * view
        projections[0, view, :3, :4] = intrinsics @ extrinsic[:3, :4]
    return images, projections, torch.linspace(2.0, 6.0, depths)[None]


def convolutions_only(network, width: int, height: int, views: int, dtype: torch.dtype, repeats: int) -> float:
    """Seconds per hypothesis of the sweep's convolutions alone, channels-last, in ``dtype`` (see module doc)."""
    generator = torch.Generator().manual_seed(0)

    def channels_last(*shape: int) -> torch.Tensor:
        return torch.randn(*shape, generator=generator).to(dtype).contiguous(memory_format=torch.channels_last)

    regularization = network.cost_regularization
    sizes = [(height, width), (height // 2, width // 2), (height // 4, width // 4), (height // 2, width // 2), (height, width)]
    calls = []
    for cell, (rows, cols) in zip(regularization.cell_list, sizes):
        calls.append((F.conv2d, channels_last(1, cell.conv.in_channels, rows, cols), cell.conv, {"padding": 1}))
    if network.omega is not None:
        conv = network.omega.reweight_network[0][0]
        calls += [(F.conv2d, channels_last(1, conv.in_channels, height, width), conv, {"padding": 1})] * (views - 1)
    transposed = {"stride": 2, "padding": 1, "output_padding": 1}
    for deconv, (rows, cols) in ((regularization.deconv_0, sizes[2]), (regularization.deconv_1, sizes[1])):
        calls.append((F.conv_transpose2d, channels_last(1, deconv.conv.in_channels, rows, cols), deconv.conv, transposed))
    calls.append((F.conv2d, channels_last(1, 8, height, width), regularization.conv_0, {"padding": 1}))
    prepared = [(op, x, conv.weight.detach().to(dtype).contiguous(memory_format=torch.channels_last),
                 conv.bias.detach().to(dtype), kwargs) for op, x, conv, kwargs in calls]

    def run() -> None:
        for op, x, weight, bias, kwargs in prepared:
            op(x, weight, bias, **kwargs)

    with torch.no_grad():
        run()
        return best_time(run, max(5, 3 * repeats))


def count_flops(network, features, projections, depth_values) -> tuple[float, float]:
    """``(sweep FLOPs for all hypotheses, feature FLOPs per image)`` by FlopCounterMode on the reference engine.

    The sweep is counted at one and two hypotheses (it is linear in D) to keep the count quick.
    """
    from torch.utils.flop_counter import FlopCounterMode

    def sweep_flops(count: int) -> int:
        with torch.no_grad(), FlopCounterMode(display=False) as counter:
            network.infer_from_features(features, projections, depth_values[:, :count], InferenceSettings(engine="reference"))
        return counter.get_total_flops()

    one, two = sweep_flops(1), sweep_flops(2)
    per_hypothesis = two - one
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        network.extract_features(features.new_zeros(1, 1, 3, *features.shape[-2:]))
    return one + per_hypothesis * (depth_values.shape[1] - 1), float(counter.get_total_flops())


def kernel_compile_seconds(repeats: int = 1) -> dict:
    """First-run compile time of the compiled CPU kernels each dtype needs (an empty cache) and their load time
    once cached, each in a fresh process that does what a run does before its first view (``compile_kernels``
    in as many processes as there are idle cores) and then a small fused sweep in that dtype; beside it the
    same in one process and in one per usable core, alternating (``repeats`` times each). Medians of: wall seconds, CPU
    seconds of the process and its helpers, the larger of the two (the helpers' CPU seconds are summed: the
    wall time where each process has a free core), and the 1-minute load average at the end of each run."""
    import tempfile

    script = (
        "import os, resource, sys, time, torch; torch.set_num_threads(1); start = time.perf_counter()\n"
        "from aarmvs.model.engines.kernel_compile import compile_kernels\n"
        "from aarmvs.model.inference import InferenceSettings\n"
        "from aarmvs.model.network import AARMVSNet\n"
        "from bench_inference import synthetic_inputs\n"
        "processes = int(sys.argv[2]) or None\n"
        "compile_kernels(sys.argv[1], processes=processes)\n"
        "model = AARMVSNet().eval(); images, projections, depths = synthetic_inputs(32, 24, 3, 2)\n"
        "dtype = torch.bfloat16 if sys.argv[1] == 'bf16' else torch.float32\n"
        "with torch.no_grad():\n"
        "    model(images, projections, depths, InferenceSettings(dtype=dtype))\n"
        "usage = [resource.getrusage(who) for who in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]\n"
        "own, helpers = (u.ru_utime + u.ru_stime for u in usage)\n"
        "print(time.perf_counter() - start, own + helpers, max(own, helpers), os.getloadavg()[0])\n"
    )
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(Path(__file__).parent), os.environ.get("PYTHONPATH", "")]))

    def run(dtype: str, processes: int, cache: str) -> list[float]:
        result = subprocess.run([sys.executable, "-c", script, dtype, str(processes)], env=dict(env, NUMBA_CACHE_DIR=cache),
                                capture_output=True, text=True, check=True)
        return [float(x) for x in result.stdout.split()[-4:]]

    report = {}
    for dtype in ("fp32", "bf16"):
        kinds = (("_one_process", 1), ("", 0), ("_all_cores", usable_cores()))
        runs: dict[str, list[list[float]]] = {suffix: [] for suffix, _ in kinds}
        for _ in range(repeats):
            for suffix, processes in kinds:
                with tempfile.TemporaryDirectory() as cache:
                    runs[suffix].append(run(dtype, processes, cache))
                    if suffix == "_all_cores":
                        cached = run(dtype, processes, cache)
        for suffix, measured in runs.items():
            wall, cpu, longest, load = (float(np.median(column)) for column in zip(*measured))
            report[f"kernel_first_run{suffix}_seconds_{dtype}"] = wall
            report[f"kernel_first_run{suffix}_cpu_seconds_{dtype}"] = cpu
            report[f"kernel_first_run{suffix}_longest_process_cpu_seconds_{dtype}"] = longest
            report[f"kernel_first_run{suffix}_load_average_{dtype}"] = load
        report[f"kernel_cached_run_seconds_{dtype}"], report[f"kernel_cached_run_cpu_seconds_{dtype}"] = cached[:2]
    return report


def efficiency_and_bf16(args: argparse.Namespace) -> dict:
    network, images, projections, depth_values, source = load_inputs(args)
    settings = {name: InferenceSettings(kernels=args.kernels, dtype=dtype)
                for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16))}
    width, height = args.size
    with torch.no_grad():
        features = network.extract_features(images)
        feature_seconds = best_time(lambda: network.extract_features(images[:, :1]), args.repeats)
    sweep_flops, feature_flops = count_flops(network, features, projections, depth_values)
    # The module-by-module reference engine (the implementation before the fused engine), on a few
    # hypotheses: the per-hypothesis speed-up of the fused engine.
    few = depth_values[:, : args.reference_depths]
    with torch.no_grad():
        reference_seconds = best_time(
            lambda: network.infer_from_features(features, projections, few, InferenceSettings(engine="reference")), 1
        ) / few.shape[1]
    # The fused engine with its eager element-wise operations (no compiled kernels), same few hypotheses.
    eager_seconds = {}
    for name in ("fp32", "bf16"):
        eager = InferenceSettings(kernels="eager", dtype=settings[name].dtype)
        with torch.no_grad():
            eager_seconds[name] = best_time(lambda: network.infer_from_features(features, projections, few, eager),
                                            args.repeats)

    conv_seconds = {name: convolutions_only(network, width, height, images.shape[1], dtype, args.repeats)
                    for name, dtype in (("fp32", torch.float32), ("bf16", torch.bfloat16))}
    results: dict[str, dict] = {}
    baselines = []
    for name in ("fp32", "bf16"):
        outputs = {}

        def run():
            with torch.no_grad():
                outputs["result"] = network.infer_from_features(features, projections, depth_values, settings[name])

        times, walls = [], []
        for _ in range(args.repeats):
            baselines.append(conv_baseline(width, height, 1))
            start = time.perf_counter()
            times.append(best_time(run, 1))
            walls.append(time.perf_counter() - start)
        baselines.append(conv_baseline(width, height, 1))
        results[name] = {"seconds": min(times), "wall": min(walls), "output": outputs["result"]}
    baseline = max(baselines)
    fp32, bf16 = results["fp32"], results["bf16"]
    index32, index16 = fp32["output"]["index"], bf16["output"]["index"]
    close = (index32 - index16).abs() <= 1
    confidence_error = (fp32["output"]["confidence"] - bf16["output"]["confidence"]).abs()[close]
    report = {
        "source": source,
        "threads": torch.get_num_threads(),
        "clock": "process CPU time" if torch.get_num_threads() == 1 else "wall time",
        "size": f"{width}x{height}",
        "views": images.shape[1],
        "depths": depth_values.shape[1],
        "conv_baseline_gflops": baseline / 1e9,
        "sweep_gflop": sweep_flops / 1e9,
        "feature_gflop_per_image": feature_flops / 1e9,
        "feature_seconds_per_image": feature_seconds,
        "fp32_sweep_seconds": fp32["seconds"],
        "fp32_sweep_wall_seconds": fp32["wall"],
        "fp32_ms_per_hypothesis": 1e3 * fp32["seconds"] / depth_values.shape[1],
        "reference_engine_ms_per_hypothesis": 1e3 * reference_seconds,
        "fused_speedup_over_reference_engine": reference_seconds * depth_values.shape[1] / fp32["seconds"],
        "kernels": args.kernels,
        "fp32_eager_kernels_ms_per_hypothesis": 1e3 * eager_seconds["fp32"] / few.shape[1],
        "bf16_eager_kernels_ms_per_hypothesis": 1e3 * eager_seconds["bf16"] / few.shape[1],
        "fp32_kernels_speedup_over_eager": eager_seconds["fp32"] / few.shape[1] / (fp32["seconds"] / depth_values.shape[1]),
        "bf16_kernels_speedup_over_eager": eager_seconds["bf16"] / few.shape[1] / (bf16["seconds"] / depth_values.shape[1]),
        "fp32_sweep_gflops": sweep_flops / fp32["seconds"] / 1e9,
        "fp32_efficiency": sweep_flops / fp32["seconds"] / baseline,
        "fp32_convolutions_only_ms_per_hypothesis": 1e3 * conv_seconds["fp32"],
        "bf16_convolutions_only_ms_per_hypothesis": 1e3 * conv_seconds["bf16"],
        "fp32_efficiency_ceiling": sweep_flops / depth_values.shape[1] / conv_seconds["fp32"] / baseline,
        "bf16_speedup_of_convolutions_alone": conv_seconds["fp32"] / conv_seconds["bf16"],
        "fp32_share_of_time_in_convolutions": conv_seconds["fp32"] * depth_values.shape[1] / fp32["seconds"],
        "bf16_share_of_time_in_convolutions": conv_seconds["bf16"] * depth_values.shape[1] / bf16["seconds"],
        "fp32_view_seconds_with_one_new_image": fp32["seconds"] + feature_seconds,
        "bf16_sweep_seconds": bf16["seconds"],
        "bf16_sweep_wall_seconds": bf16["wall"],
        "bf16_ms_per_hypothesis": 1e3 * bf16["seconds"] / depth_values.shape[1],
        "bf16_speedup": fp32["seconds"] / bf16["seconds"],
        "bf16_fp32_flop_rate_ratio": sweep_flops / fp32["seconds"] / baseline * fp32["seconds"] / bf16["seconds"],
        "bf16_within_one_hypothesis": float(close.float().mean()),
        "bf16_confidence_max_error": float(confidence_error.max()) if confidence_error.numel() else float("nan"),
        "bf16_confidence_p99_error": float(confidence_error.quantile(0.99)) if confidence_error.numel() else float("nan"),
    }
    if source.startswith("DTU scan 24 view 10, weights") and depth_values.shape[1] == 128:
        reference = np.load(REFERENCE)
        expected = np.abs(reference["depth_values_00000010"][:, None, None] - reference["depth_00000010"][None]).argmin(0)
        report["fp32_reference_index_agreement"] = float((index32[0].numpy() == expected).mean())
        report["fp32_reference_confidence_max_error"] = float(
            np.abs(fp32["output"]["confidence"][0].numpy() - reference["confidence_00000010"]).max()
        )
    return report


def memory_child(args: argparse.Namespace) -> dict:
    """One streaming forward in this (fresh) process; prints peak RSS."""
    from aarmvs.model.network import AARMVSNet
    from aarmvs.model.weights import load_network

    width, height = args.memory_size
    torch.manual_seed(0)
    try:
        network = load_network(args.weights).eval()
    except Exception:  # noqa: BLE001 - memory does not depend on the weights' values
        network = AARMVSNet().eval()
    images, projections, depth_values = synthetic_inputs(width, height, args.memory_views, args.child)
    start = time.perf_counter()
    with torch.no_grad():
        network(images, projections, depth_values, InferenceSettings(dtype=torch.bfloat16 if args.bf16 else torch.float32))
    seconds = time.perf_counter() - start
    peak = common.peak_rss_bytes()
    return {"depths": args.child, "peak_bytes": peak, "seconds": seconds}


def memory(args: argparse.Namespace) -> dict:
    report = {}
    for bf16 in (False, True) if args.memory_bf16 else (False,):
        peaks = []
        for depths in args.memory_depths:
            command = [sys.executable, __file__, "--child", str(depths), "--memory-size",
                       f"{args.memory_size[0]}x{args.memory_size[1]}", "--memory-views", str(args.memory_views),
                       "--weights", args.weights, "--threads", str(torch.get_num_threads())] + (["--bf16"] if bf16 else [])
            result = subprocess.run(command, capture_output=True, text=True, check=False)
            if result.returncode != 0:
                raise SystemExit(f"memory child D={depths} failed:\n{result.stderr}")
            peaks.append(json.loads(result.stdout.strip().splitlines()[-1]))
        name = "bf16" if bf16 else "fp32"
        sizes = [peak["peak_bytes"] for peak in peaks]
        report[name] = {
            "peaks_mb": {str(peak["depths"]): round(peak["peak_bytes"] / 2**20, 1) for peak in peaks},
            "seconds": {str(peak["depths"]): round(peak["seconds"], 1) for peak in peaks},
            "ratio": max(sizes) / min(sizes),
        }
    return report


#: ``--isa-limits``: the environments that make this machine use a smaller instruction set.
ISA_LIMITED = {
    "avx2": dict(ATEN_CPU_CAPABILITY="avx2", ONEDNN_MAX_CPU_ISA="AVX2", NUMBA_CPU_NAME="haswell"),  # an AVX2 laptop
    "avx512": dict(ONEDNN_MAX_CPU_ISA="AVX512_CORE"),  # AVX-512 without AMX
}


def isa_limited_run(limit: str, args: argparse.Namespace) -> None:
    """The efficiency part again in a fresh process under the ISA limit ``limit``, its lines prefixed."""
    command = [sys.executable, __file__, "--skip-compile", "--skip-memory", "--size", f"{args.size[0]}x{args.size[1]}",
               "--views", str(args.views), "--depths", str(args.depths), "--repeats", str(args.repeats),
               "--threads", str(args.threads), "--weights", args.weights, "--kernels", args.kernels,
               "--reference-depths", str(args.reference_depths)]
    done = subprocess.run(command, env=dict(os.environ, **ISA_LIMITED[limit]), capture_output=True, text=True)
    for line in (done.stdout + done.stderr[-2000:] * bool(done.returncode)).splitlines():
        print(f"[{limit}] {line}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", type=parse_size, default=(320, 240), help="WxH of the efficiency run")
    parser.add_argument("--views", type=int, default=5, help="views N of the efficiency run")
    parser.add_argument("--depths", type=int, default=128, help="hypotheses D of the efficiency run")
    parser.add_argument("--reference-depths", type=int, default=8, help="hypotheses timed on the reference engine")
    parser.add_argument("--repeats", type=int, default=3, help="runs per measurement (best is kept)")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--weights", default="dtu", help="weights spec for load_network")
    parser.add_argument("--kernels", default="auto", choices=("auto", "numba", "eager"),
                        help="the fused engine's element-wise backend (auto: compiled when available)")
    parser.add_argument("--skip-compile", action="store_true", help="do not time the kernels' first-run compilation")
    parser.add_argument("--compile-repeats", type=int, default=1,
                        help="first runs of each kind (all cores, one process) per dtype, alternating")
    parser.add_argument("--skip-efficiency", action="store_true", help="only the memory part")
    parser.add_argument("--isa-limits", nargs="*", default=[], choices=sorted(ISA_LIMITED),
                        help="also run the efficiency part under these ISA limits (avx2: an AVX2 laptop, "
                             "avx512: AVX-512 without AMX), each in a fresh process")
    parser.add_argument("--skip-memory", action="store_true", help="only the efficiency and bf16 parts")
    parser.add_argument("--memory-size", type=parse_size, default=(800, 600), help="WxH of the memory runs")
    parser.add_argument("--memory-views", type=int, default=7, help="views N of the memory runs")
    parser.add_argument("--memory-depths", type=int, nargs="+", default=[8, 64], help="hypothesis counts compared")
    parser.add_argument("--memory-bf16", action="store_true", help="also measure the memory under bf16 autocast")
    parser.add_argument("--child", type=int, default=0, help=argparse.SUPPRESS)
    parser.add_argument("--bf16", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    if args.child:
        print(json.dumps(memory_child(args)))
        return
    print(cpu_description())
    print(f"threads {torch.get_num_threads()}, load {os.getloadavg()[0]:.1f}")
    if not args.skip_efficiency:
        report = efficiency_and_bf16(args)
        for key, value in report.items():
            print(f"{key:40s} {value:.4g}" if isinstance(value, float) else f"{key:40s} {value}")
        efficiency, rate = report["fp32_efficiency"], report["bf16_fp32_flop_rate_ratio"]
        target = 0.45 if any(os.environ.get(name) for name in ISA_LIMITS) else 0.50  # under ISA limits, native
        print(f"TARGET fp32 efficiency >= {target:.2f}: {efficiency:.2f} ({'met' if efficiency >= target else 'NOT met'}); "
              f"the convolutions alone reach {report['fp32_efficiency_ceiling']:.2f}")
        met = rate >= 1.0 and report["bf16_within_one_hypothesis"] >= 0.99
        print(f"TARGET bf16 sweep at >= 1.0x the plain conv's fp32 FLOP rate (fp32_efficiency * bf16_speedup), "
              f">= 99% within one hypothesis: {rate:.2f}, {report['bf16_within_one_hypothesis']:.2%} "
              f"({'met' if met else 'NOT met'}); the convolutions alone are "
              f"{report['bf16_speedup_of_convolutions_alone']:.2f}x faster in bf16")
    if not args.skip_compile and args.kernels != "eager":
        compile_report = kernel_compile_seconds(args.compile_repeats)
        for key, value in compile_report.items():
            print(f"{key:40s} {value:.4g}")
        fp32, bf16 = compile_report["kernel_first_run_seconds_fp32"], compile_report["kernel_first_run_seconds_bf16"]
        print(f"TARGET a first run compiles its dtype's kernels in <= 15 s ({usable_cores()} cores): fp32 {fp32:.1f} s, "
              f"bf16 {bf16:.1f} s ({'met' if max(fp32, bf16) <= 15 else 'NOT met'}; load average "
              f"{compile_report['kernel_first_run_load_average_fp32']:.1f} and "
              f"{compile_report['kernel_first_run_load_average_bf16']:.1f}: other work on the cores slows it)")
    for limit in args.isa_limits:
        isa_limited_run(limit, args)
    if not args.skip_memory:
        report = memory(args)
        for name, values in report.items():
            print(f"memory {name}: peak RSS MB by D {values['peaks_mb']}, seconds {values['seconds']}, "
                  f"ratio {values['ratio']:.3f}")
        fp32 = report["fp32"]
        met = fp32["ratio"] <= 1.05 and max(fp32["peaks_mb"].values()) < 1536
        print(f"TARGET memory D-independent within 5% and < 1.5 GB fp32: ratio {fp32['ratio']:.3f}, "
              f"peak {max(fp32['peaks_mb'].values()):.0f} MB ({'met' if met else 'NOT met'})")


if __name__ == "__main__":
    main()
