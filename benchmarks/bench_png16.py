"""Times reading and writing a 16-bit RGB PNG (1000 x 1000) through ``aarmvs.io.images``.

Run: ``.venv/bin/python benchmarks/bench_png16.py [--size N] [--repeat K]``. Prints the best of K runs
of ``write_image`` and ``read_image`` (imagecodecs' libpng), and the file size. The image is a smooth
gradient with noise in the low bits, like a 16-bit photograph.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np

from aarmvs.io.images import read_image, write_image
from common import best_time, machine_line


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", type=int, default=1000)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    print(machine_line())
    v, u = np.mgrid[0 : args.size, 0 : args.size]
    noise = np.random.default_rng(0).integers(0, 50, (args.size, args.size, 3))
    image = (np.stack([u * 60 % 65535, v * 50 % 65535, (u + v) * 20 % 65535], axis=-1) + noise).astype(np.uint16)
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "image.png"
        write = best_time(lambda: write_image(path, image), args.repeat)
        read = best_time(lambda: read_image(path), args.repeat)
        assert np.array_equal(read_image(path), image)
        print(f"{args.size}x{args.size} 16-bit RGB: write {write:.3f} s, read {read:.3f} s, "
              f"{path.stat().st_size / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
