"""Time and peak memory of one training step (forward, loss, backward, Adam), with and without
gradient checkpointing over depth chunks.

    .venv/bin/python benchmarks/bench_training.py                 # the small setting only (short)
    .venv/bin/python benchmarks/bench_training.py --paper         # + the paper's 160x128, N=7, D=192
    .venv/bin/python benchmarks/bench_training.py --case 640x512:7:192 --device cuda   # custom W x H : N : D

Each case runs in its own process, so the peak memory of one does not hide another's: on CUDA the
peak of ``torch.cuda.max_memory_allocated`` during the timed steps, on the CPU the process's peak
resident set (``ru_maxrss``) minus its resident set before the first step. Inputs are random
images with a sideways camera rig (timing and memory do not depend on the image content).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

from common import current_rss_bytes, parse_size, peak_rss_bytes

SMALL = "64x48:3:16"
PAPER = "160x128:7:192"


def _parse_case(text: str) -> tuple[int, int, int, int]:
    size, views, depths = text.split(":")
    width, height = parse_size(size)
    return width, height, int(views), int(depths)


def _inputs(width: int, height: int, views: int, depths: int, batch: int, device):
    import torch

    generator = torch.Generator().manual_seed(0)
    images = torch.randn(batch, views, 3, height, width, generator=generator)
    focal = 1.1 * width
    projections = torch.eye(4).repeat(batch, views, 1, 1)
    projections[..., :3, :3] = torch.tensor([[focal, 0, width / 2], [0, focal, height / 2], [0, 0, 1]])
    for view in range(1, views):
        projections[:, view, 0, 3] = focal * 20.0 * view
    depth_values = torch.linspace(425.0, 935.0, depths).repeat(batch, 1)
    depth = torch.full((batch, height, width), 600.0)
    mask = torch.ones(batch, height, width, dtype=torch.bool)
    return [t.to(device) for t in (images, projections, depth_values, depth, mask)]


def run_one(case: str, chunk: int, device_name: str, batch: int, repeat: int, threads: int) -> dict:
    """One case in this process: a warm-up step, then ``repeat`` timed steps."""
    import torch

    from aarmvs.model.network import AARMVSNet
    from aarmvs.training.trainer import TrainingForward

    torch.set_num_threads(threads)
    device = torch.device(device_name)
    width, height, views, depths = _parse_case(case)
    torch.manual_seed(0)
    network = AARMVSNet().to(device).train()
    forward = TrainingForward(network, chunk)
    optimizer = torch.optim.Adam(network.parameters(), lr=1e-3)
    inputs = _inputs(width, height, views, depths, batch, device)

    def step() -> None:
        optimizer.zero_grad(set_to_none=True)
        loss, _ = forward(*inputs)
        loss.backward()
        optimizer.step()

    baseline = current_rss_bytes()
    step()  # warm-up: allocator pools, Adam state
    if device.type == "cuda":
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats(device)
    seconds = []
    for _ in range(repeat):
        start = time.perf_counter()
        step()
        if device.type == "cuda":
            torch.cuda.synchronize()
        seconds.append(time.perf_counter() - start)
    if device.type == "cuda":
        peak, kind = torch.cuda.max_memory_allocated(device), "cuda max allocated"
    else:
        peak, kind = peak_rss_bytes() - baseline, "cpu peak RSS increase"
    return {"case": case, "chunk": chunk, "batch": batch, "device": device_name, "threads": threads,
            "seconds_per_step": min(seconds), "peak_bytes": peak, "memory": kind}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--case", action="append", help="W x H : views : depths (repeatable); default: the small one")
    parser.add_argument("--paper", action="store_true", help=f"also run the paper's setting {PAPER}")
    parser.add_argument("--chunks", type=int, nargs="+", default=[0, 8], help="checkpoint chunk sizes (0 = off)")
    parser.add_argument("--device", default="cpu", help="cpu or cuda")
    parser.add_argument("--batch", type=int, default=1, help="samples per step")
    parser.add_argument("--repeat", type=int, default=1, help="timed steps per case (the fastest is reported)")
    parser.add_argument("--threads", type=int, default=2, help="torch CPU threads")
    parser.add_argument("--json", type=Path, help="also write the results to this JSON file")
    parser.add_argument("--one", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:  # a child process: one case, result as JSON on stdout
        case, chunk = args.one.split("@")
        print(json.dumps(run_one(case, int(chunk), args.device, args.batch, args.repeat, args.threads)))
        return 0
    cases = list(args.case or [SMALL]) + ([PAPER] if args.paper else [])
    results = []
    print(f"{'W x H : N : D':>16} {'chunk':>6} {'s/step':>9} {'peak MiB':>10}  memory")
    for case in cases:
        for chunk in args.chunks:
            command = [sys.executable, __file__, "--one", f"{case}@{chunk}", "--device", args.device,
                       "--batch", str(args.batch), "--repeat", str(args.repeat), "--threads", str(args.threads)]
            completed = subprocess.run(command, capture_output=True, text=True)
            if completed.returncode != 0:
                print(f"{case:>16} {chunk:>6}  failed: {completed.stderr.strip().splitlines()[-1:]}")
                continue
            result = json.loads(completed.stdout.strip().splitlines()[-1])
            results.append(result)
            print(f"{case:>16} {chunk:>6} {result['seconds_per_step']:>9.2f} {result['peak_bytes'] / 2**20:>10.1f}  "
                  f"{result['memory']}")
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
