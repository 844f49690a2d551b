"""Times the float64 convolutions of the reference engine: ``F.conv2d`` against the shifted products.

Run: ``.venv/bin/python benchmarks/bench_convolution.py [--repeat K]``. For each 3x3 convolution shape of
the network's sweep at the tiny reference size (160x120: ConvLSTM cells 0, 4, 3 and 1, the reweighting
convolution over two source views, the score convolution) it prints the best of K calls of
``F.conv2d`` and of :func:`aarmvs.model.engines.convolution.shifted_conv3x3` in process CPU
milliseconds (one thread), their ratio and the largest relative difference.
"""

from __future__ import annotations

import argparse
import time

import torch
import torch.nn.functional as F

from aarmvs.model.engines.convolution import shifted_conv3x3
from common import best_time, machine_line

#: (name, batch, input channels, output channels, height, width).
SHAPES = [("cell 0", 1, 48, 64, 120, 160), ("cell 4", 1, 40, 32, 120, 160), ("cell 3", 1, 48, 64, 60, 80),
          ("cell 1", 1, 32, 64, 60, 80), ("reweighting", 2, 32, 4, 120, 160), ("score", 1, 8, 1, 120, 160)]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    print(machine_line())
    generator = torch.Generator().manual_seed(0)
    for name, batch, channels, outputs, height, width in SHAPES:
        inputs = torch.randn(batch, channels, height, width, generator=generator, dtype=torch.float64)
        weight = torch.randn(outputs, channels, 3, 3, generator=generator, dtype=torch.float64)
        bias = torch.randn(outputs, generator=generator, dtype=torch.float64)
        plain = best_time(lambda: F.conv2d(inputs, weight, bias, padding=1), args.repeat, time.process_time)
        shifted = best_time(lambda: shifted_conv3x3(inputs, weight, bias), args.repeat, time.process_time)
        expected = F.conv2d(inputs, weight, bias, padding=1)
        error = float((shifted_conv3x3(inputs, weight, bias) - expected).abs().max() / expected.abs().max())
        print(f"{name:12s} {batch}x{channels}x{height}x{width} -> {outputs}: conv2d {plain * 1e3:6.1f} ms, "
              f"shifted {shifted * 1e3:6.1f} ms, {plain / shifted:.2f}x, relative difference {error:.1e}")


if __name__ == "__main__":
    main()
