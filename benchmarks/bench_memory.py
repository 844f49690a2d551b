"""Peak memory and time of streaming inference at two hypothesis counts (same size and views).

Each hypothesis count runs in a fresh subprocess so that peaks do not mix. On CUDA the peak is
``torch.cuda.max_memory_allocated``; on the CPU it is the process' peak resident set size
(``resource.getrusage(...).ru_maxrss``), reported in total and as the increase during inference.
Streaming inference keeps O(H*W) state, so the peaks at D=16 and D=128 should differ by < 10%.

    python benchmarks/bench_memory.py --size 320x256 --views 3 --depths 16 128 [--device cuda] [--bf16]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

from common import parse_size, peak_rss_bytes


def measure(args: argparse.Namespace) -> dict:
    """One run in this process: build the network and inputs, then time one streaming forward."""
    import torch

    from aarmvs.model.inference import InferenceSettings
    from aarmvs.model.network import AARMVSNet
    from aarmvs.model.weights import load_network

    device = torch.device(args.device)
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = (AARMVSNet() if args.weights == "random" else load_network(args.weights)).to(device).eval()
    width, height = args.size
    images = torch.randn(1, args.views, 3, height, width, device=device)
    # A rig of cameras translated along x, looking at depths 2..6.
    projections = torch.eye(4, device=device).repeat(1, args.views, 1, 1)
    intrinsics = torch.tensor([[0.8 * width, 0, width / 2], [0, 0.8 * width, height / 2], [0, 0, 1.0]], device=device)
    for view in range(args.views):
        extrinsic = torch.eye(4, device=device)
        extrinsic[0, 3] = -0.1 * view
        projections[0, view, :3, :4] = intrinsics @ extrinsic[:3, :4]
    depth_values = torch.linspace(2.0, 6.0, args.child, device=device)[None]
    settings = InferenceSettings(dtype=torch.bfloat16 if args.bf16 else torch.float32)

    if device.type == "cuda":
        model(images, projections, depth_values[:, :2], settings)  # warm-up (kernels, allocator) outside the measurement
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
        baseline = torch.cuda.memory_allocated()
    else:
        baseline = peak_rss_bytes()
    start = time.perf_counter()
    model(images, projections, depth_values, settings)
    if device.type == "cuda":
        torch.cuda.synchronize()
    seconds = time.perf_counter() - start
    if device.type == "cuda":
        peak = torch.cuda.max_memory_allocated()
    else:
        peak = peak_rss_bytes()
    return {"depths": args.child, "peak_bytes": peak, "increase_bytes": peak - baseline, "seconds": seconds}


def run_child(args: argparse.Namespace, depths: int) -> dict:
    command = [sys.executable, __file__, "--child", str(depths), "--size", f"{args.size[0]}x{args.size[1]}",
               "--views", str(args.views), "--device", args.device, "--weights", args.weights, "--threads", str(args.threads)]
    if args.bf16:
        command.append("--bf16")
    result = subprocess.run(command, capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise SystemExit(f"child run for D={depths} failed:\n{result.stderr}")
    return json.loads(result.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--size", type=parse_size, default=(320, 256), help="input WIDTHxHEIGHT (multiples of 4)")
    parser.add_argument("--views", type=int, default=3, help="views per depth map (reference + sources)")
    parser.add_argument("--depths", type=int, nargs=2, default=(16, 128), help="the two hypothesis counts")
    parser.add_argument("--device", default="cpu", help="torch device (cpu, cuda)")
    parser.add_argument("--weights", default="random", help="'random', 'dtu', 'blended' or a weights path")
    parser.add_argument("--threads", type=int, default=0, help="CPU threads (0: torch default)")
    parser.add_argument("--bf16", action="store_true", help="run under bfloat16 autocast")
    parser.add_argument("--child", type=int, default=0, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.child:
        print(json.dumps(measure(args)))
        return 0
    results = [run_child(args, depths) for depths in args.depths]
    unit = "MiB"
    kind = "CUDA max_memory_allocated" if args.device.startswith("cuda") else "peak RSS"
    print(f"size {args.size[0]}x{args.size[1]}, N={args.views}, device {args.device}, bf16={args.bf16}")
    for result in results:
        print(
            f"D={result['depths']:4d}: {kind} {result['peak_bytes'] / 2**20:9.1f} {unit} "
            f"(+{result['increase_bytes'] / 2**20:8.1f} {unit} during inference), "
            f"{result['seconds']:8.2f} s per view, {1e3 * result['seconds'] / result['depths']:7.1f} ms per hypothesis"
        )
    low, high = results
    ratio = high["peak_bytes"] / low["peak_bytes"]
    print(f"peak ratio D={high['depths']}/D={low['depths']}: {ratio:.3f} ({'OK' if abs(ratio - 1) < 0.10 else 'FAIL'}: must differ < 10%)")
    return 0 if abs(ratio - 1) < 0.10 else 1


if __name__ == "__main__":
    sys.exit(main())
