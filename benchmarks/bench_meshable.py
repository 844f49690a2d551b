"""Times the check that a cloud has enough distinct points for Poisson (``aarmvs mesh``'s input check).

Run: ``.venv/bin/python benchmarks/bench_meshable.py [--points N] [--repeat K]``. Prints the best of K
runs of ``has_distinct_rows`` (the first rows looked at first) and of the plain count it stands for,
``len(np.unique(points, axis=0))`` (a sort of all rows), on N float32 points of a surface.
"""

from __future__ import annotations

import argparse

import numpy as np

from aarmvs.mesh.poisson import MIN_DISTINCT_POINTS, has_distinct_rows
from common import best_time, machine_line


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=1_000_000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    print(machine_line())
    rng = np.random.default_rng(0)
    points = rng.uniform(-1.0, 1.0, (args.points, 3)).astype(np.float32)
    points[:, 2] = np.sin(points[:, 0] * 3.0) * 0.2  # a surface, as a fused cloud is
    passes = best_time(lambda: has_distinct_rows(points, MIN_DISTINCT_POINTS), args.repeat)
    plain = best_time(lambda: len(np.unique(points, axis=0)) >= MIN_DISTINCT_POINTS, args.repeat)
    print(f"{args.points:,} points: has_distinct_rows {passes:.3f} s, np.unique(axis=0) {plain:.3f} s "
          f"({plain / max(passes, 1e-9):.0f} times as long)")


if __name__ == "__main__":
    main()
