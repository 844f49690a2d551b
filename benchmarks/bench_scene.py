"""A whole ``aarmvs depth`` process on DTU scan 24: one worker against the default workers, fp32 and bf16.

    .venv/bin/python benchmarks/bench_scene.py [--views 6] [--size 320x240] [--num-views 5] [--num-depths 128]

Runs ``aarmvs depth ../shared/data/dtu_scan24_mvsnet`` with the released DTU weights on reference views
``0..views-1`` four times, each in a fresh process with a fresh output folder and otherwise default
settings: ``--workers 1`` (in-line, torch's default threads) and the default (one single-threaded worker
per physical core), in fp32 and in bf16. The time is the whole process (start-up, weights, images,
network, writing), divided by the views. OMP_NUM_THREADS and MKL_NUM_THREADS are removed from the
runs' environment, so that each run uses its defaults. Prints ``key value`` lines:

    fp32_one_worker_seconds_per_view, fp32_workers_seconds_per_view, workers_speedup_fp32,
    fp32_workers (the default count), fp32_one_worker_peak_mib, fp32_peak_mib_per_worker, and the same for bf16

(peak memory is each process's resident high-water mark, which for a worker includes the pages it
shares with the parent). ``--one-thread`` adds a one-worker run with OMP_NUM_THREADS=1 (one core),
``workers_speedup_over_one_thread_*`` and ``workers_speedup_ceiling_*`` = ``workers * one_worker /
one_thread``: the speed-up over the one-worker process that the workers would reach if each ran as
fast as one thread alone (the one-worker process runs its convolutions on torch's default threads, so it is
faster than one thread). ``--repeats N`` runs the settings in turn N times and reports medians (this
machine's timings move 10-30% between runs); the peak memory is the last run's. A quick check: ``--views 2 --size 160x120 --num-depths 16``.
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from aarmvs.shared import shared_folder
from common import cpu_description, machine_line

SCENE = shared_folder("data", "dtu_scan24_mvsnet")
WORKERS_LINE = re.compile(r"workers: (\d+), peak memory per worker (\d+) MiB")


def run_depth(args: argparse.Namespace, dtype: str, workers: str | None, threads: int | None = None) -> tuple[float, int, int]:
    """Seconds of one whole ``aarmvs depth`` process, its worker count and peak MiB per worker.

    ``threads``: OMP_NUM_THREADS for the process (None: unset, torch's default)."""
    aarmvs = Path(sys.executable).parent / "aarmvs"
    env = {key: value for key, value in os.environ.items() if key not in ("OMP_NUM_THREADS", "MKL_NUM_THREADS")}
    env.update({"OMP_NUM_THREADS": str(threads)} if threads is not None else {})
    with tempfile.TemporaryDirectory(prefix="bench_scene_") as out:
        command = [str(aarmvs), "depth", str(args.scene), "-o", out, "--weights", args.weights,
                   "--max-size", args.size, "--num-views", str(args.num_views), "--num-depths", str(args.num_depths),
                   "--ref-views", f"0-{args.views - 1}", "--dtype", dtype, "--quiet"]
        command += ["--workers", workers] if workers is not None else []
        start = time.perf_counter()
        result = subprocess.run(command, capture_output=True, text=True, env=env)
        seconds = time.perf_counter() - start
    if result.returncode != 0:
        sys.exit(f"bench_scene: {' '.join(command)} failed:\n{result.stderr.strip()}")
    match = WORKERS_LINE.search(result.stdout)
    if match is None:
        sys.exit(f"bench_scene: no 'workers:' line in the output of {' '.join(command)}:\n{result.stdout}")
    return seconds, int(match.group(1)), int(match.group(2))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--views", type=int, default=6, help="reference views 0..views-1 of scan 24")
    parser.add_argument("--size", default="320x240", help="network input limit WxH")
    parser.add_argument("--num-views", type=int, default=5, help="views per reference N")
    parser.add_argument("--num-depths", type=int, default=128, help="hypotheses D")
    parser.add_argument("--dtypes", default="fp32,bf16", help="precisions to time, comma-separated")
    parser.add_argument("--weights", default="dtu", help="released weights name or checkpoint path")
    parser.add_argument("--scene", type=Path, default=SCENE, help="the scene (default: DTU scan 24 in ../shared)")
    parser.add_argument("--one-thread", action="store_true",
                        help="also time --workers 1 with OMP_NUM_THREADS=1 (one core: *_one_thread_seconds_per_view)")
    parser.add_argument("--repeats", type=int, default=1, help="runs of each setting, in turn; medians are reported")
    args = parser.parse_args()
    if args.repeats < 1:
        sys.exit("bench_scene: --repeats must be at least 1")
    if not args.scene.is_dir():
        sys.exit(f"bench_scene: {args.scene}: scene folder not found")

    print(cpu_description())
    print(f"views {args.views}")
    print(f"size {args.size}")
    print(f"num_views {args.num_views}")
    print(f"num_depths {args.num_depths}")
    print(f"cpus {len(os.sched_getaffinity(0))}")
    print(f"machine {machine_line()}")
    print(f"repeats {args.repeats}")
    for dtype in args.dtypes.split(","):
        runs: dict[str, list[float]] = {"one": [], "many": [], "single": []}
        for _ in range(args.repeats):  # in turn, so that a slow spell of the machine hits every setting
            seconds, _, one_peak = run_depth(args, dtype, "1")
            runs["one"].append(seconds)
            seconds, workers, many_peak = run_depth(args, dtype, None)
            runs["many"].append(seconds)
            if args.one_thread:
                runs["single"].append(run_depth(args, dtype, "1", threads=1)[0])
        one_seconds, many_seconds = statistics.median(runs["one"]), statistics.median(runs["many"])
        print(f"{dtype}_one_worker_seconds_per_view {one_seconds / args.views:.2f}")
        print(f"{dtype}_workers_seconds_per_view {many_seconds / args.views:.2f}")
        print(f"{dtype}_workers {workers}")
        print(f"workers_speedup_{dtype} {one_seconds / many_seconds:.2f}")
        print(f"{dtype}_one_worker_peak_mib {one_peak}")
        print(f"{dtype}_peak_mib_per_worker {many_peak}")
        if args.one_thread:
            single_seconds = statistics.median(runs["single"])
            print(f"{dtype}_one_thread_seconds_per_view {single_seconds / args.views:.2f}")
            print(f"workers_speedup_over_one_thread_{dtype} {single_seconds / many_seconds:.2f}")
            print(f"workers_speedup_ceiling_{dtype} {workers * one_seconds / single_seconds:.2f}")
        if args.repeats > 1:
            print(f"{dtype}_seconds_per_run " + " ".join(f"{key}={','.join(f'{t:.1f}' for t in times)}"
                                                       for key, times in runs.items() if times))
        sys.stdout.flush()


if __name__ == "__main__":
    main()
