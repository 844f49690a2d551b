"""The whole depth stage against the authors' own code, on the same views, inputs and hypotheses, in one run.

    .venv/bin/python benchmarks/bench_authors.py --authors-code PATH [--python PYTHON] [--ref-views 0-5]
        [--size 320x240] [--num-views 5] [--num-depths 128] [--interval-scale 1.6] [-o bench_output/authors]
        [-- aarmvs depth flags]

``PATH`` is a checkout of the authors' repository (github.com/QT-Zhu/AA-RMVSNet, MIT; its code is not part
of this project and is only run from there). Both run as whole processes, start to finish, on DTU scan 24
(``../shared/data/dtu_scan24_mvsnet``) over the reference views ``--ref-views`` (the authors' ``eval.py``
goes through every view of ``pair.txt``, so it gets a copy of the scene whose ``pair.txt`` lists only
those), each reference with the first N-1 sources of ``pair.txt``, the images resized to ``--size``, and
the hypotheses ``depth_min + k * 2.5 mm * interval_scale``, k < D:

1. the authors' ``eval.py`` with the released DTU weights (``../shared/weights/model_dtu_v2.ckpt``), in
   fp32 on the CPU at torch's default threads. Their code calls ``.cuda()`` throughout, loads the
   checkpoint onto CUDA, imports torchvision (for training summaries) and fixes N at 7 in ``eval.py``; a
   small start-up script run before it makes ``.cuda()`` return the tensor or module itself, loads onto
   the CPU, stands an empty module in for torchvision and hands their dataset ``--num-views`` (nothing of
   their code is changed or copied);
2. ``aarmvs depth`` with its defaults otherwise (workers, dtype, kernels, refinement), plus any flags after
   ``--``.

Prints the wall and CPU seconds (user + system of the process and its children) of each, their ratio, and
how far the two depth maps lie apart: the share of pixels within one hypothesis step (the same network
on the same inputs; the image resampling differs slightly). Writes the JSON to OUT/bench.json.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from common import cpu_description, parse_ids, parse_size  # the sibling module (run from benchmarks/ or the repository)

#: Runs before the authors' eval.py (in its folder): CPU instead of CUDA, and N views instead of eval.py's 7.
AUTHORS_START = """
import functools, runpy, sys, types
import torch
import torch.nn as nn

torch.Tensor.cuda = lambda self, *args, **kwargs: self
nn.Module.cuda = lambda self, *args, **kwargs: self
torch.load = functools.partial(torch.load, map_location="cpu")  # the checkpoint's tensors were saved on CUDA
# Their utils.py imports torchvision.utils for training summaries only; torchvision does not install beside
# the CPU torch, so an empty module stands in (a call into it would fail loudly).
sys.modules["torchvision"] = types.ModuleType("torchvision")
sys.modules["torchvision.utils"] = sys.modules["torchvision"].utils = types.ModuleType("torchvision.utils")
import datasets

views, find = int(sys.argv[1]), datasets.find_dataset_def


def with_views(name):
    dataset = find(name)

    class Dataset(dataset):
        def __init__(self, datapath, listfile, mode, nviews, *args, **kwargs):
            super().__init__(datapath, listfile, mode, views, *args, **kwargs)

    return Dataset


datasets.find_dataset_def = with_views
sys.argv = ["eval.py", *sys.argv[2:]]
runpy.run_path("eval.py", run_name="__main__")
"""
SCAN = "scan24"


def timed(command: list[str], log: Path, cwd: Path | None = None) -> dict:
    """Runs ``command`` to its end (output to ``log``); its wall seconds and CPU seconds (with its children)."""
    before, started = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
    with open(log, "w") as handle:
        done = subprocess.run(command, cwd=cwd, stdout=handle, stderr=subprocess.STDOUT)
    wall, after = time.perf_counter() - started, resource.getrusage(resource.RUSAGE_CHILDREN)
    if done.returncode != 0:
        sys.exit(f"{command[0]} ... failed (exit {done.returncode}); its output: {log}")
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return {"wall_seconds": round(wall, 2), "cpu_seconds": round(cpu, 2)}


def scene_of_views(scene: Path, views: list[int], root: Path) -> Path:
    """``root/scan24``: ``scene``'s images and cams (linked) with a pair.txt of only ``views``' entries."""
    lines = (scene / "pair.txt").read_text().split("\n")
    entries = {int(lines[1 + 2 * i]): lines[2 + 2 * i] for i in range(int(lines[0]))}
    target = root / SCAN
    target.mkdir(parents=True)
    for name in ("images", "cams"):
        (target / name).symlink_to((scene / name).resolve())
    (target / "pair.txt").write_text(f"{len(views)}\n" + "".join(f"{view}\n{entries[view]}\n" for view in views))
    (root / "list.txt").write_text(SCAN + "\n")
    return target


def agreement(ours: Path, theirs: Path, views: list[int], step: float) -> dict:
    """Per view, the share of pixels whose depths lie within one hypothesis ``step`` of each other."""
    from aarmvs.io.pfm import read_pfm

    shares = {}
    for view in views:
        a, b = read_pfm(ours / "depth" / f"{view:08d}.pfm"), read_pfm(theirs / f"{view:08d}.pfm")
        shares[view] = round(float(np.mean(np.abs(a - b) <= step)), 4) if a.shape == b.shape else None
    return shares


def main() -> None:
    from aarmvs.shared import shared_folder

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--authors-code", type=Path, required=True, help="a checkout of QT-Zhu/AA-RMVSNet")
    parser.add_argument("--python", default=sys.executable,
                        help="the interpreter for their code: torch, numpy, pillow and opencv-python-headless")
    parser.add_argument("--ref-views", type=parse_ids, default="0-5", help="reference views")
    parser.add_argument("--size", type=parse_size, default="320x240", help="network input WxH")
    parser.add_argument("--num-views", type=int, default=5, help="N: the reference and N-1 sources")
    parser.add_argument("--num-depths", type=int, default=128, help="D")
    parser.add_argument("--interval-scale", type=float, default=1.6, help="hypothesis step in 2.5 mm")
    parser.add_argument("-o", "--output", type=Path, default=Path("bench_output/authors"), help="output folder")
    parser.add_argument("flags", nargs=argparse.REMAINDER, help="extra aarmvs depth flags (after --)")
    args = parser.parse_args()
    code = args.authors_code.resolve()
    if not (code / "eval.py").is_file() or not (code / "datasets" / "data_eval_transform.py").is_file():
        sys.exit(f"{code}: not a checkout of QT-Zhu/AA-RMVSNet (no eval.py, datasets/data_eval_transform.py)")
    if args.output.exists():
        sys.exit(f"{args.output}: exists; give a new folder")
    scene, weights = shared_folder("data", "dtu_scan24_mvsnet"), shared_folder("weights") / "model_dtu_v2.ckpt"
    scan = scene_of_views(scene, args.ref_views, args.output / "scene")
    width, height = args.size
    authors_out = args.output / "authors"
    authors = timed([args.python, "-c", AUTHORS_START, str(args.num_views), "--dataset=data_eval_transform",
                     "--batch_size=1", "--inverse_depth=False", f"--numdepth={args.num_depths}",
                     f"--interval_scale={args.interval_scale}", f"--max_h={height}", f"--max_w={width}",
                     "--image_scale=1.0", f"--testpath={scan.parent.resolve()}",
                     f"--testlist={(args.output / 'scene' / 'list.txt').resolve()}", f"--loadckpt={weights}",
                     f"--outdir={authors_out.resolve()}"], args.output / "authors.log", cwd=code)
    flags = [flag for flag in args.flags if flag != "--"]
    ours = timed([sys.executable, "-m", "aarmvs", "depth", str(scan), "-o", str(args.output / "ours"),
                  "--num-views", str(args.num_views), "--num-depths", str(args.num_depths),
                  "--interval-scale", str(args.interval_scale), "--max-size", f"{width}x{height}", "--quiet",
                  *flags], args.output / "ours.log")
    theirs = next(authors_out.glob(f"*/{SCAN}/depth_est_0"))
    result = {
        "machine": cpu_description(), "views": args.ref_views, "size": f"{width}x{height}", "N": args.num_views,
        "D": args.num_depths, "interval_scale": args.interval_scale, "aarmvs_flags": flags,
        "authors": authors, "aarmvs": ours,
        "wall_ratio": round(authors["wall_seconds"] / ours["wall_seconds"], 2),
        "cpu_ratio": round(authors["cpu_seconds"] / ours["cpu_seconds"], 2),
        "within_one_step": agreement(args.output / "ours", theirs, args.ref_views, 2.5 * args.interval_scale),
    }
    (args.output / "bench.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
