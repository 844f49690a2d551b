"""The options of structure from motion (``aarmvs sfm``, and ``aarmvs reconstruct`` on photos).

Kept apart from the stage's code (and from pycolmap) so that the command line can build its flags
without loading it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Literal

from aarmvs.errors import AarmvsError

Matcher = Literal["auto", "exhaustive", "retrieval", "sequential", "vocabtree"]

#: ``auto`` image size: this many times the depth stage's longest input side (SfM's cameras then err by a
#: fraction of a depth-map pixel), at least :data:`MIN_AUTO_IMAGE_SIZE` (fewer pixels lose registrations).
DEPTH_SIDE_FACTOR = 3
MIN_AUTO_IMAGE_SIZE = 1000
#: ``auto`` features: this many at 1600 pixels, in proportion to the image area, at least
#: :data:`MIN_AUTO_FEATURES` (matching, most of SfM's time, grows faster than they do: COLMAP's 8192 at
#: 1600 pixels made matching 49 photos take most of an hour).
AUTO_FEATURES_AT_1600 = 4096
MIN_AUTO_FEATURES = 2048
#: ``auto`` matching is exhaustive up to this many photos (190 pairs; about what ``retrieval`` with 10
#: partners per photo matches there), ``retrieval`` beyond (``vocabtree`` when a tree file is given).
EXHAUSTIVE_PHOTOS = 20


@dataclass
class SfmOptions:
    """Structure-from-motion settings (all part of the fingerprint that decides reuse)."""

    camera_model: str = "SIMPLE_RADIAL"
    """COLMAP camera model estimated before undistortion (SIMPLE_RADIAL, OPENCV, ...)."""
    single_camera: bool = True
    """One shared camera (intrinsics) when all photos have the same size."""
    max_image_size: int = 0
    """Longest side of the images SIFT sees; 0: from the depth stage's input (3x its longest side, at
    least 1000 pixels, at most the photos')."""
    max_features: int = 0
    """SIFT features per photo; 0: 4096 at 1600 pixels, in proportion to the image area (at least 2048)."""
    matcher: Matcher = "auto"
    """exhaustive (every pair), retrieval (each photo with the photos its strongest features match best,
    in any order; aarmvs.sfm.retrieval), sequential (neighbours in name order), vocabtree (nearest photos
    by the vocabulary tree --vocab-tree) or auto (exhaustive up to 20 photos, else vocabtree with
    --vocab-tree, else retrieval)."""
    retrieval_partners: int = 10
    """Photos each photo is matched with by the retrieval matcher (its best-scoring ones)."""
    retrieval_features: int = 256
    """Largest-scale features per photo that the retrieval matcher's first pass compares."""
    sequential_overlap: int = 10
    """Photos after each one that the sequential matcher pairs it with."""
    quadratic_overlap: bool = True
    """The sequential matcher also pairs each photo with those 2^k places on beyond the overlap (COLMAP's
    default: loops in a walk close)."""
    vocab_tree: Path | None = None
    """A COLMAP vocabulary-tree file, for the vocabtree matcher."""
    gpu: str = "auto"
    """CUDA SIFT and matching: auto (when pycolmap was built with CUDA), cpu or cuda."""
    masks: Path | None = None
    """A folder of masks for feature extraction (aarmvs.io.masks.find_mask: NAME.png, NAME or by
    number; nonzero = keep); unset: the photo folder's masks/ if present."""
    max_reprojection_error: float = 1.5
    """Observations that reproject further than this from their feature (pixels of the image SIFT saw) are
    dropped by the mapper, and points left with fewer than two (COLMAP's ``filter_max_reproj_error``, 4 in
    COLMAP). Measured on the 49 DTU scan 24 photos at 1000 pixels: 1.5 gives a mean reprojection error of
    0.43 px against 0.59 px with 4, the same registered photos and camera centres (docs/performance.md)."""
    num_sources: int = 10
    """Source views per reference view in pair.txt."""

    def validate(self) -> SfmOptions:
        """These options, checked (reads nothing but file existence); raises :class:`AarmvsError`."""
        from aarmvs.io.importers.colmap import CAMERA_MODELS

        if self.camera_model not in CAMERA_MODELS:
            raise AarmvsError(f"unknown camera model {self.camera_model!r}: choose one of {', '.join(CAMERA_MODELS)}")
        if self.max_image_size != 0 and self.max_image_size < 64:
            raise AarmvsError(f"--sfm-max-image-size must be 0 (auto) or at least 64, got {self.max_image_size}")
        if self.max_features != 0 and self.max_features < 64:
            raise AarmvsError(f"--sfm-max-features must be 0 (auto) or at least 64, got {self.max_features}")
        if self.matcher not in ("auto", "exhaustive", "retrieval", "sequential", "vocabtree"):
            raise AarmvsError(f"--matcher must be auto, exhaustive, retrieval, sequential or vocabtree, got {self.matcher!r}")
        if self.retrieval_partners < 1:
            raise AarmvsError(f"--retrieval-partners must be at least 1, got {self.retrieval_partners}")
        if self.retrieval_features < 2:
            raise AarmvsError(f"--retrieval-features must be at least 2, got {self.retrieval_features}")
        if self.sequential_overlap < 1:
            raise AarmvsError(f"--sequential-overlap must be at least 1, got {self.sequential_overlap}")
        if self.vocab_tree is not None and not Path(self.vocab_tree).is_file():
            raise AarmvsError(f"{self.vocab_tree}: vocabulary tree file does not exist")
        if self.matcher == "vocabtree" and (self.vocab_tree is None or not Path(self.vocab_tree).is_file()):
            raise AarmvsError(f"--matcher vocabtree needs --vocab-tree FILE (got {self.vocab_tree})")
        if self.gpu not in ("auto", "cpu", "cuda"):
            raise AarmvsError(f"--sfm-gpu must be auto, cpu or cuda, got {self.gpu!r}")
        if self.masks is not None and not Path(self.masks).is_dir():
            raise AarmvsError(f"{self.masks}: mask folder does not exist")
        if not self.max_reprojection_error > 0:
            raise AarmvsError(f"--sfm-max-reprojection-error must be above 0 pixels, got {self.max_reprojection_error}")
        if self.num_sources < 1:
            raise AarmvsError(f"--num-sources must be at least 1, got {self.num_sources}")
        return self

    def sized_for(self, photos: int, photo_side: int, depth_side: int | None) -> SfmOptions:
        """These options with ``auto`` values decided for ``photos`` photos whose longest side is ``photo_side``
        and a depth stage whose input's longest side is ``depth_side`` (None: unknown, the minimum size)."""
        size = self.max_image_size or min(photo_side, max(MIN_AUTO_IMAGE_SIZE, DEPTH_SIDE_FACTOR * (depth_side or 0)))
        scale = min(size, photo_side) / 1600
        features = self.max_features or max(MIN_AUTO_FEATURES, round(AUTO_FEATURES_AT_1600 * scale**2))
        matcher = self.matcher
        if matcher == "auto":
            matcher = "exhaustive" if photos <= EXHAUSTIVE_PHOTOS else "vocabtree" if self.vocab_tree else "retrieval"
        return replace(self, max_image_size=size, max_features=features, matcher=matcher)

    def to_dict(self) -> dict:
        """JSON-ready values."""
        values = asdict(self)
        for key in ("vocab_tree", "masks"):
            values[key] = str(values[key]) if values[key] is not None else None
        return values
