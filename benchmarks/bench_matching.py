"""Matchers side by side on the same photos' features: pairs, time, registration, reprojection error, cameras.

    .venv/bin/python benchmarks/bench_matching.py --photos 0-48 [--matchers exhaustive retrieval] [--partners 10]

SIFT runs once on DTU scan 24 photos (``../shared/data/dtu_scan24/images``) with the ``auto`` sizes of
``aarmvs reconstruct`` (1000 pixels, 2048 features for the CPU default depth input); each matcher then
matches a copy of that feature database and incremental mapping runs on it, as ``aarmvs sfm`` does. Per
matcher it prints the pairs matched, the wall and process CPU seconds of matching (the retrieval
pass included) and mapping, the registered photos, the mean reprojection error and, against the
first matcher's model after a similarity alignment of the camera centres, the median and largest
centre distance as a share of the rig's extent. Prints the CPU model first, one JSON object last.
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--photos", type=parse_ids, default="0-48", help="DTU scan 24 photo numbers")
    parser.add_argument("--matchers", nargs="+", default=["exhaustive", "retrieval"],
                        help="matchers in order (the first is the reference for the cameras)")
    parser.add_argument("--partners", type=int, default=10, help="retrieval partners per photo")
    parser.add_argument("--retrieval-features", type=int, default=256, help="features of the retrieval pass")
    parser.add_argument("--depth-side", type=int, default=320, help="the depth stage's longest input side")
    args = parser.parse_args()

    from aarmvs.sfm.colmap import extract_features, map_photos, match_features, require_pycolmap, summarize
    from aarmvs.sfm.options import SfmOptions
    from aarmvs.shared import shared_folder

    print(cpu_description())
    print(f"load {os.getloadavg()[0]:.1f}")
    pycolmap = require_pycolmap()
    data = shared_folder("data", "dtu_scan24") / "images"
    names = [f"{number:06d}.png" for number in args.photos]
    base = SfmOptions(retrieval_partners=args.partners, retrieval_features=args.retrieval_features)
    sized = base.sized_for(len(names), 1600, args.depth_side)
    work = Path(tempfile.mkdtemp(prefix="bench_matching_"))
    try:
        photos = work / "photos"
        photos.mkdir()
        for name in names:
            (photos / name).symlink_to((data / name).resolve())
        features_db = work / "features.db"
        _, wall, cpu = timed(extract_features, pycolmap, features_db, photos, sorted(photos.iterdir()), sized, None, False)
        result = {"cpu": cpu_description(), "photos": len(names), "sift_size": sized.max_image_size,
                  "features": sized.max_features, "features_seconds": round(wall, 1), "features_cpu": round(cpu, 1),
                  "matchers": {}}
        reference = None
        for matcher in args.matchers:
            options = SfmOptions(**{**sized.to_dict(), "matcher": matcher, "vocab_tree": None, "masks": None})
            run = work / matcher
            run.mkdir()
            database = run / "database.db"
            shutil.copyfile(features_db, database)
            pairs, match_wall, match_cpu = timed(match_features, pycolmap, database, names, options, run, False)
            (_, model), map_wall, map_cpu = timed(map_photos, pycolmap, database, photos, run / "sparse", len(names), options,
                                                   False)
            summary = summarize(model, [photos / n for n in names], 0.0)
            entry = {"pairs": pairs, "matching_seconds": round(match_wall, 1), "matching_cpu": round(match_cpu, 1),
                     "mapping_seconds": round(map_wall, 1), "mapping_cpu": round(map_cpu, 1),
                     "registered": summary.registered, "points": summary.points,
                     "reprojection_error": round(summary.reprojection_error, 3),
                     "mean_track_length": round(summary.mean_track_length, 2)}
            found = centres(model)
            if reference is None:
                reference = found
            else:
                shared = sorted(set(found) & set(reference))
                target = np.stack([reference[n] for n in shared])
                residual = similarity_residuals(np.stack([found[n] for n in shared]), target)
                extent = float(np.linalg.norm(target - target.mean(0), axis=1).max())
                entry["centre_distance_median_of_extent"] = round(float(np.median(residual)) / extent, 6)
                entry["centre_distance_max_of_extent"] = round(float(residual.max()) / extent, 6)
            result["matchers"][matcher] = entry
            print(matcher, json.dumps(entry), flush=True)
        print(json.dumps(result, indent=2))
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
