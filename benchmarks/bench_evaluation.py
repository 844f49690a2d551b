"""Times the point-cloud evaluation on 1 million predicted vs 1 million ground-truth points.

Run: ``.venv/bin/python benchmarks/bench_evaluation.py [--points N]``. Prints one line per stage.
The clouds are DTU-like (mm): the ground truth a 1000 x 1000 grid at 0.2 mm on a wavy surface, the
prediction the same number of points with 0.3 mm noise and 2 % outliers; the DTU protocol runs with an
all-observed mask and the plane below the surface.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from common import Stopwatch, machine_line


def make_clouds(count: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    side = int(round(np.sqrt(count)))
    coordinates = np.arange(side) * 0.2
    x, y = np.meshgrid(coordinates, coordinates, indexing="ij")
    z = 5.0 * np.sin(x / 20.0) * np.cos(y / 25.0) + 50.0
    gt = np.stack([x.ravel(), y.ravel(), z.ravel()], axis=1)
    rng = np.random.default_rng(seed)
    pred = gt[rng.permutation(len(gt))] + rng.normal(0.0, 0.3, size=gt.shape)
    outliers = rng.random(len(pred)) < 0.02
    pred[outliers] += rng.uniform(-30, 30, size=(int(outliers.sum()), 3))
    return pred, gt


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--points", type=int, default=1_000_000, help="points per cloud")
    args = parser.parse_args()
    print(machine_line())

    from aarmvs.evaluation.dtu import ObservationMask, evaluate_dtu
    from aarmvs.evaluation.pointcloud import accuracy_completeness, fscore_from_distances
    from aarmvs.evaluation.tanks import TanksOptions, evaluate_tanks

    pred, gt = make_clouds(args.points)
    print(f"prediction {len(pred)} points, ground truth {len(gt)} points")

    with Stopwatch() as watch:
        result = accuracy_completeness(pred, gt, max_dist=20.0)
        scores = fscore_from_distances(result.pred_distances, result.gt_distances, 1.0)
    print(f"generic accuracy/completeness + F-score: {watch} "
          f"(acc {result.accuracy.mean:.4f}, comp {result.completeness.mean:.4f}, F@1 {scores.fscore:.4f})")

    low, high = np.minimum(pred.min(0), gt.min(0)) - 1, np.maximum(pred.max(0), gt.max(0)) + 1
    shape = tuple(int(v) for v in np.ceil((high - low) / 1.0) + 1)
    mask = ObservationMask(np.ones(shape, dtype=bool), np.stack([low, high]), 1.0)
    with Stopwatch() as watch:
        dtu = evaluate_dtu(pred, gt, mask, np.array([0.0, 0.0, 1.0, 0.0]))
    print(f"DTU protocol (thinning 0.2 mm, mask, plane, 20 mm): {watch} "
          f"(thinned to {len(dtu.pred_points)}, acc {dtu.accuracy.mean:.4f}, comp {dtu.completeness.mean:.4f})")

    with Stopwatch() as watch:
        tanks = evaluate_tanks(pred, gt, TanksOptions(tau=1.0))
    print(f"Tanks and Temples (voxel 0.5, tau 1.0, curves): {watch} "
          f"(F {tanks.scores.fscore:.4f})")


if __name__ == "__main__":
    main()
