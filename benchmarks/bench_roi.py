"""What the region of interest removes on DTU scan 24: points outside the object masks, and the object kept.

Run::

    aarmvs sfm PHOTOS -o SFM                      # a few of dtu_scan24/images, e.g. 000000-000009.png
    aarmvs reconstruct ../shared/data/dtu_scan24_mvsnet -o RUN --roi none [--ref-views 0-9 --preset fast]
    .venv/bin/python benchmarks/bench_roi.py --run RUN --sfm SFM [--idr ../shared/data/dtu_scan24]

The depth maps of RUN (the calibrated DTU layout) are fused twice with the run's fusion settings: with
no region and with the box of SFM's sparse points seen by 3 or more photos (:mod:`aarmvs.pipeline.fusion.roi`),
moved into DTU's frame by the similarity that maps the SfM cameras' centres onto DTU's (photo
``000007.png`` is DTU view 7). A point is on the object when it lies inside the mask (``mask/%03d.png``)
of every one of the 49 views whose image it falls in (the masks' visual hull). Prints, per fusion, the
points, the share off the object, and the share of the unbounded cloud's object points that are kept.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from aarmvs.pipeline.fusion.roi import MARGIN, PERCENTILE


def similarity(source: np.ndarray, target: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """``(s, R, t)`` with ``target ~ s R source + t`` in the least-squares sense (Umeyama 1991)."""
    mu_s, mu_t = source.mean(axis=0), target.mean(axis=0)
    a, b = source - mu_s, target - mu_t
    u, d, vt = np.linalg.svd(b.T @ a / len(source))
    sign = np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))])
    rotation = u @ sign @ vt
    scale = float(np.trace(np.diag(d) @ sign) / (a ** 2).sum(axis=1).mean())
    return scale, rotation, mu_t - scale * rotation @ mu_s


def sfm_box_in_dtu_frame(sfm: Path, dtu_cams: Path, percentile: float, margin: float):
    """The ROI of the SfM scene's sparse points, in DTU's frame, and the camera fit's RMS error (mm)."""
    from aarmvs.geometry.camera import Camera
    from aarmvs.io.cams import read_cam
    from aarmvs.io.importers.colmap import find_model_folder, read_model
    from aarmvs.pipeline.fusion.roi import MIN_TRACK, box_of_points, sparse_points

    model = read_model(find_model_folder(sfm / "sparse"))
    sfm_centres, dtu_centres = [], []
    for image in model.images.values():
        view = int(Path(image.name).stem)
        sfm_centres.append(-image.rotation().T @ image.tvec)
        cam = read_cam(dtu_cams / f"{view:08d}_cam.txt")
        dtu_centres.append(Camera.from_extrinsic(cam.intrinsic, cam.extrinsic, 1600, 1200).center)
    sfm_centres, dtu_centres = np.array(sfm_centres), np.array(dtu_centres)
    scale, rotation, shift = similarity(sfm_centres, dtu_centres)
    fit = np.sqrt(np.mean(np.sum((scale * sfm_centres @ rotation.T + shift - dtu_centres) ** 2, axis=1)))
    points = scale * sparse_points(sfm) @ rotation.T + shift
    box = box_of_points(points, f"{len(points)} sparse points seen by >= {MIN_TRACK} of {len(sfm_centres)} photos",
                        percentile, margin)
    return box, float(fit)


def on_object(points: np.ndarray, idr: Path, dtu_cams: Path) -> np.ndarray:
    """Which points lie inside every mask whose image they fall in (all 49 views)."""
    from aarmvs.geometry.camera import Camera
    from aarmvs.io.cams import read_cam
    from aarmvs.io.images import read_image

    inside = np.ones(len(points), dtype=bool)
    for mask_path in sorted((idr / "mask").glob("*.png")):
        view = int(mask_path.stem)
        mask = np.asarray(read_image(mask_path))
        mask = (mask.max(axis=2) if mask.ndim == 3 else mask) > 127
        cam = read_cam(dtu_cams / f"{view:08d}_cam.txt")
        camera = Camera.from_extrinsic(cam.intrinsic, cam.extrinsic, mask.shape[1], mask.shape[0])
        uv, z = camera.project(points)
        u, v = np.round(uv[:, 0]).astype(np.int64), np.round(uv[:, 1]).astype(np.int64)
        seen = (z > 0) & (u >= 0) & (u < mask.shape[1]) & (v >= 0) & (v < mask.shape[0])
        inside[seen] &= mask[v[seen], u[seen]]
    return inside


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--run", type=Path, required=True, help="output folder of reconstruct on dtu_scan24_mvsnet")
    parser.add_argument("--sfm", type=Path, required=True, help="an SfM scene of some of dtu_scan24's photos")
    parser.add_argument("--idr", type=Path, default=Path("../shared/data/dtu_scan24"), help="its mask/ folder")
    parser.add_argument("--dtu", type=Path, default=Path("../shared/data/dtu_scan24_mvsnet"), help="its cams/")
    parser.add_argument("--percentile", type=float, default=PERCENTILE, help="the box's percentile on each axis")
    parser.add_argument("--margin", type=float, default=MARGIN, help="the box's widening on every side")
    args = parser.parse_args()

    import torch

    from aarmvs.io.pairs import read_pairs
    from aarmvs.io.layout import OutputLayout
    from aarmvs.pipeline.fusion.fuse import fuse_scene
    from aarmvs.pipeline.fusion.options import FusionOptions
    from aarmvs.pipeline.run.reconstruct import load_depth_outputs

    outputs = OutputLayout(args.run)
    settings = json.loads(outputs.settings.read_text())
    fusion = {**settings["fusion"], "levels": tuple(settings["fusion"]["levels"])}
    pairs = {ref: [src for src, _ in sources] for ref, sources in read_pairs(outputs.pairs).items()}
    ids = [view for view in sorted(pairs) if outputs.is_finished(view)]
    depths, confidences, cameras, images, resolutions = load_depth_outputs(
        outputs, ids, torch.device("cpu"), settings["depth"].get("refine", "none"))
    box, fit = sfm_box_in_dtu_frame(args.sfm, args.dtu / "cams", args.percentile, args.margin)
    print(f"{len(ids)} views of {args.run}; SfM cameras fitted to DTU's within {fit:.2f} mm RMS; {box.describe()}")
    clouds = {}
    for name, roi in (("no region", None), ("SfM box", box)):
        clouds[name] = fuse_scene(depths, confidences, cameras, images, pairs, FusionOptions(**fusion),
                                  resolutions=resolutions, roi=roi).points
    kept_on_object = {name: on_object(points, args.idr, args.dtu / "cams") for name, points in clouds.items()}
    reference = kept_on_object["no region"].sum()
    for name, points in clouds.items():
        on = kept_on_object[name]
        print(f"{name:>10}: {len(points):>8} points, {100 * (1 - on.mean()):5.1f}% off the object masks, "
              f"object points kept {100 * on.sum() / reference:6.2f}%")


if __name__ == "__main__":
    main()
