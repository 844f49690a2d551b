"""The largest values accepted for the numbers that set sizes (memory, time) — one home for every maximum.

Each is far past any real use and small enough that the work it sets fits a machine; a larger value
in a flag or a file is refused with one line before anything runs. docs/reliability.md lists them.
"""

from __future__ import annotations

#: Depth hypotheses D: 8x the authors' 512 (a 4096-hypothesis probability volume at 800x600 is 0.5 GB).
MAX_NUM_DEPTHS = 4096
#: Views per reference N: pair.txt lists 10 sources; 64 is far past any use.
MAX_NUM_VIEWS = 64
#: An image side (``--max-size``, training width/height): 16384 px, a 268-megapixel image.
MAX_IMAGE_SIDE = 16384
#: Pixels of an image file read (Pillow's decompression-bomb guard): 2^28 = 268 megapixels, e.g.
#: 16384x16384; ``--max-image-pixels`` (or ``AARMVS_MAX_IMAGE_PIXELS``) raises it.
MAX_IMAGE_PIXELS = 2**28
#: Samples of a Tanks and Temples cumulative curve (``--tanks-curve-stretch`` x ``curve_steps_per_tau``;
#: about 80 bytes each): the benchmark's 5 x 100 = 500, the largest accepted 10^6 (80 MB).
MAX_CURVE_SAMPLES = 1_000_000
