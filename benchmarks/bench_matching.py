"""Matchers and mapper outlier bounds side by side on the same photos' features: pairs, time, registration,
reprojection error, cameras against the calibration.

    .venv/bin/python benchmarks/bench_matching.py --photos 0-48 [--matchers exhaustive retrieval] [--partners 10] \
        [--reprojection-errors 1.5 4] [--work DIR]

SIFT runs once on DTU scan 24 photos (``../shared/data/dtu_scan24/images``) with the ``auto`` sizes of
``aarmvs reconstruct`` (1000 pixels, 2048 features for the CPU default depth input); each matcher then
matches a copy of that feature database, and incremental mapping runs on a copy of the matches once per
mapper outlier bound (``--sfm-max-reprojection-error``), as ``aarmvs sfm`` does. Per matcher and bound it
prints the pairs matched, the wall and process CPU seconds of matching (the retrieval pass included) and
mapping, the registered photos, the points, COLMAP's mean reprojection error (the mean over points of their
observations' mean) and the mean over observations, and the median and largest distance of the camera
centres from DTU's calibrated ones (``../shared/data/dtu_scan24_mvsnet/cams``; photo ``000007.png`` is view 7)
after a similarity alignment, as a share of the rig's extent; from the second entry on, the same against
the first entry's centres. ``--work DIR`` keeps the feature database (``features.db``) and each matcher's
matches (``MATCHER.db``) there and reuses them in a later run with the same photos. Prints the CPU model
first, one JSON object last.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from bench_roi import similarity  # the sibling modules (run from benchmarks/ or the repository)
from common import cpu_description, parse_ids

from aarmvs.sfm.options import SfmOptions


def timed(function, *args):
    start, start_cpu = time.perf_counter(), time.process_time()
    value = function(*args)
    return value, time.perf_counter() - start, time.process_time() - start_cpu


def similarity_residuals(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Distances between ``target`` and ``source`` (both ``(n, 3)``) after the least-squares similarity
    that maps ``source`` onto ``target``."""
    scale, rotation, shift = similarity(source, target)
    return np.linalg.norm(target - (scale * source @ rotation.T + shift), axis=1)


def centres(model) -> dict[str, np.ndarray]:
    return {image.name: np.asarray(image.projection_center()) for image in model.images.values() if image.has_pose}


def calibrated_centres(names: list[str]) -> dict[str, np.ndarray]:
    """DTU's calibrated camera centres of the photos named ``NNNNNN.png`` (view NNNNNN)."""
    from aarmvs.geometry.camera import Camera
    from aarmvs.io.cams import read_cam
    from aarmvs.shared import shared_folder

    cams = shared_folder("data", "dtu_scan24_mvsnet") / "cams"
    found = {}
    for name in names:
        cam = read_cam(cams / f"{int(Path(name).stem):08d}_cam.txt")
        found[name] = Camera.from_extrinsic(cam.intrinsic, cam.extrinsic, 1600, 1200).center
    return found


def centre_distances(found: dict[str, np.ndarray], reference: dict[str, np.ndarray]) -> tuple[float, float]:
    """Median and largest distance of ``found``'s centres from ``reference``'s after a similarity alignment,
    as shares of the reference rig's extent."""
    shared = sorted(set(found) & set(reference))
    target = np.stack([reference[n] for n in shared])
    residual = similarity_residuals(np.stack([found[n] for n in shared]), target)
    extent = float(np.linalg.norm(target - target.mean(0), axis=1).max())
    return round(float(np.median(residual)) / extent, 6), round(float(residual.max()) / extent, 6)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--photos", type=parse_ids, default="0-48", help="DTU scan 24 photo numbers")
    parser.add_argument("--matchers", nargs="+", default=["exhaustive", "retrieval"],
                        help="matchers in order (the first is the reference for the cameras)")
    parser.add_argument("--partners", type=int, default=10, help="retrieval partners per photo")
    parser.add_argument("--retrieval-features", type=int, default=256, help="features of the retrieval pass")
    parser.add_argument("--depth-side", type=int, default=320, help="the depth stage's longest input side")
    parser.add_argument("--reprojection-errors", type=float, nargs="+", default=[SfmOptions.max_reprojection_error],
                        help="mapper outlier bounds in pixels (--sfm-max-reprojection-error), each mapped per matcher")
    parser.add_argument("--work", type=Path, help="a folder that keeps the features and matches for a later run")
    args = parser.parse_args()

    from aarmvs.sfm.colmap import (extract_features, map_photos, match_features, observation_errors, require_pycolmap,
                                   summarize)
    from aarmvs.shared import shared_folder

    print(cpu_description())
    print(f"load {os.getloadavg()[0]:.1f}")
    pycolmap = require_pycolmap()
    data = shared_folder("data", "dtu_scan24") / "images"
    names = [f"{number:06d}.png" for number in args.photos]
    base = SfmOptions(retrieval_partners=args.partners, retrieval_features=args.retrieval_features)
    sized = base.sized_for(len(names), 1600, args.depth_side)
    calibrated = calibrated_centres(names)
    work = args.work or Path(tempfile.mkdtemp(prefix="bench_matching_"))
    try:
        key = json.dumps({"photos": names, "options": sized.to_dict()}, sort_keys=True)
        key_file = work / "work.json"
        if key_file.is_file() and key_file.read_text() != key:
            raise SystemExit(f"{work}: holds the features of other photos or SfM sizes; use another --work folder")
        work.mkdir(parents=True, exist_ok=True)
        key_file.write_text(key)
        photos = work / "photos"
        if not photos.is_dir():
            photos.mkdir(parents=True)
            for name in names:
                (photos / name).symlink_to((data / name).resolve())
        features_db = work / "features.db"
        result = {"cpu": cpu_description(), "photos": len(names), "sift_size": sized.max_image_size,
                  "features": sized.max_features, "entries": {}}
        if not features_db.is_file():
            staged = work / "features.partial.db"
            staged.unlink(missing_ok=True)
            _, wall, cpu = timed(extract_features, pycolmap, staged, photos, sorted(photos.iterdir()), sized, None, False)
            staged.rename(features_db)
            result.update(features_seconds=round(wall, 1), features_cpu=round(cpu, 1))
        reference = None
        for matcher in args.matchers:
            matches, timing = match_once(pycolmap, work, features_db, names, sized, matcher, match_features)
            for bound in args.reprojection_errors:
                options = SfmOptions(**{**sized.to_dict(), "matcher": matcher, "vocab_tree": None, "masks": None,
                                        "max_reprojection_error": bound})
                run = Path(tempfile.mkdtemp(prefix=f"{matcher}_", dir=work))
                database = run / "database.db"
                shutil.copyfile(matches, database)
                (_, model), map_wall, map_cpu = timed(map_photos, pycolmap, database, photos, run / "sparse", len(names),
                                                      options, False)
                summary = summarize(model, [photos / n for n in names], 0.0)
                found = centres(model)
                median, largest = centre_distances(found, calibrated)
                entry = {**timing, "mapping_seconds": round(map_wall, 1), "mapping_cpu": round(map_cpu, 1),
                         "registered": summary.registered, "points": summary.points,
                         "reprojection_error": round(summary.reprojection_error, 3),
                         "observation_error_mean": round(float(observation_errors(model).mean()), 3),
                         "mean_track_length": round(summary.mean_track_length, 2),
                         "centre_distance_median_of_extent": median, "centre_distance_max_of_extent": largest}
                if reference is None:
                    reference = found
                else:
                    entry["first_entry_distance_median_of_extent"], entry["first_entry_distance_max_of_extent"] = (
                        centre_distances(found, reference))
                shutil.rmtree(run, ignore_errors=True)
                label = f"{matcher} {bound:g} px"
                result["entries"][label] = entry
                print(label, json.dumps(entry), flush=True)
        print(json.dumps(result, indent=2))
    finally:
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)


def match_once(pycolmap, work: Path, features_db: Path, names: list[str], sized, matcher: str, match_features):
    """The matches of ``matcher`` (``work/MATCHER.db``, made from a copy of the features unless there) and the
    timing of that matching (empty where reused)."""
    matches = work / f"{matcher}.db"
    if matches.is_file():
        return matches, {}
    options = SfmOptions(**{**sized.to_dict(), "matcher": matcher, "vocab_tree": None, "masks": None})
    run = Path(tempfile.mkdtemp(prefix=f"match_{matcher}_", dir=work))
    shutil.copyfile(features_db, run / "database.db")
    pairs, wall, cpu = timed(match_features, pycolmap, run / "database.db", names, options, run, False)
    (run / "database.db").rename(matches)
    shutil.rmtree(run, ignore_errors=True)
    return matches, {"pairs": pairs, "matching_seconds": round(wall, 1), "matching_cpu": round(cpu, 1)}


if __name__ == "__main__":
    main()
