"""Plain photos to a cloud: ``aarmvs reconstruct PHOTOS -o OUT`` on DTU scan 24 photos, timed, with mask coverage.

    .venv/bin/python benchmarks/bench_photos.py [--photos 10-19] [-o OUT] [-- extra reconstruct flags]
    .venv/bin/python benchmarks/bench_photos.py --photos 0-48 -o bench_output/photos49   # the 49 photos

Links the photos ``../shared/data/dtu_scan24/images/%06d.png`` into ``OUT/photos`` (as a new user's
folder of photos), runs ``aarmvs reconstruct OUT/photos -o OUT/run`` with the extra flags (none: the
defaults, ``auto``), and reports the stage times and, per view, the share of DTU's object mask
(``mask/%03d.png``) that the fused points cover when projected into the view at the network
resolution. The SfM views are undistorted photos (a few pixels smaller); each object mask is resized
to its view's undistorted size first, which is within a pixel of undistorting it at these sizes.
Prints one JSON object and writes it to OUT/bench.json. Run it twice with other depth flags to see
the SfM stage reused.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from common import cpu_description  # the sibling module (run from benchmarks/ or the repository)


def main() -> None:
    from aarmvs.cli import main as aarmvs
    from aarmvs.io.layout import OutputLayout
    from common import parse_ids
    from aarmvs.shared import shared_folder

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--photos", type=parse_ids, default="10-19", help="DTU scan 24 photo numbers")
    parser.add_argument("-o", "--output", type=Path, default=Path("bench_output/photos"), help="output folder")
    parser.add_argument("flags", nargs=argparse.REMAINDER, help="extra aarmvs reconstruct flags (after --)")
    args = parser.parse_args()
    data = shared_folder("data", "dtu_scan24")
    photos = args.output / "photos"
    photos.mkdir(parents=True, exist_ok=True)
    for number in args.photos:
        link = photos / f"{number:06d}.png"
        if not link.exists():
            link.symlink_to((data / "images" / link.name).resolve())
    run = args.output / "run"
    flags = [flag for flag in args.flags if flag != "--"]
    start = time.perf_counter()
    code = aarmvs(["reconstruct", str(photos), "-o", str(run), *flags])
    seconds = time.perf_counter() - start
    if code:
        sys.exit(code)
    outputs = OutputLayout(run)
    summary = json.loads(outputs.summary.read_text())
    coverage = photo_mask_coverage(run, data / "mask")
    sfm = json.loads((outputs.sfm_scene / "sfm.json").read_text())
    result = {
        "cpu": cpu_description(), "photos": len(args.photos), "flags": flags, "seconds": round(seconds, 1),
        "sfm": {key: sfm["summary"][key] for key in ("registered", "points", "reprojection_error", "mean_track_length",
                                                      "seconds", "stage_seconds")},
        "sfm_options": {key: sfm["fingerprint"]["options"][key] for key in ("max_image_size", "max_features", "matcher")},
        "stage_seconds": {k: round(v, 1) for k, v in summary["seconds"].items()}, "points": summary["points"],
        "min_mask_coverage": round(min(coverage.values()), 4),
        "mean_mask_coverage": round(sum(coverage.values()) / len(coverage), 4),
        "per_view_coverage": {str(k): round(v, 4) for k, v in coverage.items()},
        "warnings": summary.get("warnings", []),
    }
    (args.output / "bench.json").write_text(json.dumps(result, indent=2) + "\n")
    print(json.dumps(result, indent=2))


def photo_mask_coverage(run: Path, mask_dir: Path) -> dict[int, float]:
    """Per view of ``run/sfm_scene``, the share of its photo's object mask the fused points cover."""
    from PIL import Image

    from aarmvs.geometry.camera import Camera
    from aarmvs.io.cams import read_cam
    from aarmvs.io.ply import read_ply
    from aarmvs.io.layout import OutputLayout
    from aarmvs.io.scene import read_scene
    from aarmvs.pipeline.depth.options import DepthOptions
    from aarmvs.pipeline.depth.prepare import plan_geometry, preview_image
    from aarmvs.pipeline.run.reconstruct import mask_coverage

    outputs = OutputLayout(run)
    scene = read_scene(outputs.sfm_scene)
    record = json.loads((outputs.sfm_scene / "sfm.json").read_text())
    settings = json.loads(outputs.settings.read_text())["depth"]
    prepare = DepthOptions.from_values({"max_size": settings["max_size"], "fit": settings["fit"]}).prepare
    cameras, masks = {}, {}
    for view_id, photo, *_ in record["views"]:
        size = scene.views[view_id].camera.size
        mask = Image.open(mask_dir / f"{int(Path(photo).stem):03d}.png").convert("L").resize(size, Image.NEAREST)
        geometry = plan_geometry(*size, prepare)
        masks[view_id] = preview_image(np.repeat(np.asarray(mask)[..., None], 3, axis=2), geometry)[..., 0] > 127
        cam = read_cam(outputs.cam(view_id))
        cameras[view_id] = Camera.from_extrinsic(cam.intrinsic, cam.extrinsic, *geometry.size)
    return mask_coverage(read_ply(outputs.fused_cloud).points, cameras, masks)


if __name__ == "__main__":
    main()
