"""What structure from motion is about to do and about how long it takes, said before it starts.

The estimate is a model of COLMAP's three costs on the CPU, each per core (extraction runs one photo per
core, matching and mapping use every core): SIFT in proportion to the pixels it sees, matching in
proportion to the pairs times a power of the features (fitted: 1.33), mapping in proportion to the photos, and so are undistortion and writing the scene. Its rates were measured on a 2-core
AMD EPYC (Zen 1, AVX2) with ``benchmarks/bench_photos.py``'s SfM stage on DTU scan 24 photos (see docs/performance.md);
they are CPU seconds, so on a busy machine the stages take longer than said.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from aarmvs.progress import format_seconds
from aarmvs.sfm.options import SfmOptions

#: CPU seconds of SIFT per megapixel it sees (6 and 10 photos at 1000x750: 17.6 and 27.7 s).
FEATURE_SECONDS_PER_MEGAPIXEL = 3.9
#: CPU seconds of matching and verifying one pair of photos with 2048 features each (45 pairs: 31.7 s;
#: 15 pairs with 3200 features took 5.9 s in another run: the busy machine's spread, the larger kept).
MATCH_SECONDS_PER_PAIR = 0.7
#: Matching grows with the features to this power: fitted to the rate above and 4.4 CPU s per pair with
#: 8192 features at 1600 pixels (49 scan 24 photos, about 2,600 of 3,261 s on 2 cores of an Intel Xeon).
MATCH_FEATURE_EXPONENT = 1.33
#: CPU seconds of incremental mapping per photo (bundle adjustments included; 49 photos with the 1.5 px
#: outlier bound: 53.5 and 57.8 s after retrieval and exhaustive matching, 24.4 and 31.9 s with COLMAP's 4 px).
MAP_SECONDS_PER_PHOTO = 1.2
#: CPU seconds per photo of undistortion and the scene's files (6 and 10 photos: 7.3 and 11.9 s).
SCENE_SECONDS_PER_PHOTO = 1.2
#: Exhaustive matching estimated above this many seconds comes with a suggestion of another matcher.
LONG_MATCHING_SECONDS = 600.0


@dataclass(frozen=True)
class SfmPlan:
    """Structure from motion about to run (``options`` with every ``auto`` decided)."""

    photos: int
    photo_size: tuple[int, int]
    pairs: int
    options: SfmOptions
    cores: int

    def sift_size(self) -> tuple[int, int]:
        """The size SIFT sees the photos at (COLMAP scales down to ``max_image_size``, never up)."""
        width, height = self.photo_size
        scale = min(1.0, self.options.max_image_size / max(width, height))
        return round(width * scale), round(height * scale)

    def stage_seconds(self) -> dict[str, float]:
        """Estimated seconds of features, matching, mapping and the scene (undistortion, files)."""
        width, height = self.sift_size()
        features = self.photos * width * height / 1e6 * FEATURE_SECONDS_PER_MEGAPIXEL
        matching = self.pairs * MATCH_SECONDS_PER_PAIR * (self.options.max_features / 2048) ** MATCH_FEATURE_EXPONENT
        mapping = self.photos * MAP_SECONDS_PER_PHOTO
        scene = self.photos * SCENE_SECONDS_PER_PHOTO
        return {name: seconds / self.cores for name, seconds in
                (("features", features), ("matching", matching), ("mapping", mapping), ("scene", scene))}

    def describe(self) -> str:
        """The SfM plan line, and a suggestion when exhaustive matching would be long."""
        stages = self.stage_seconds()
        width, height = self.sift_size()
        matcher = "vocabulary-tree" if self.options.matcher == "vocabtree" else self.options.matcher
        pairs = ("" if self.options.matcher == "vocabtree" else
                 f" of up to {self.pairs} pairs" if self.options.matcher == "retrieval" else f" of {self.pairs} pairs")
        line = (f"SfM plan: {self.photos} photos at {width}x{height} (from {self.photo_size[0]}x{self.photo_size[1]}), "
                f"up to {self.options.max_features} features each, {matcher} matching{pairs}, {self.cores} cores: about "
                f"{format_seconds(sum(stages.values()))} ("
                + ", ".join(f"{name} {format_seconds(seconds)}" for name, seconds in stages.items()) + ")")
        if self.options.matcher == "exhaustive" and stages["matching"] > LONG_MATCHING_SECONDS:
            line += ("\nexhaustive matching is most of that: --matcher retrieval matches each photo with its best "
                     "partners only (photos in any order), --matcher sequential photos taken in order (a walk, a video)")
        return line


def sfm_plan(photos: int, photo_size: tuple[int, int], pairs: int, options: SfmOptions) -> SfmPlan:
    """The plan of an SfM run on ``photos`` photos of ``photo_size`` (the largest) matching ``pairs`` pairs."""
    return SfmPlan(photos, photo_size, pairs, options, max(os.cpu_count() or 1, 1))
