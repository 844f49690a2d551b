"""The options of structure from motion (``aarmvs sfm``, and ``aarmvs reconstruct`` on photos).

Kept apart from the stage's code (and from pycolmap) so that the command line can build its flags
without loading it.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

from aarmvs.errors import AarmvsError

Matcher = Literal["exhaustive", "sequential", "vocabtree"]


@dataclass
class SfmOptions:
    """Structure-from-motion settings (all part of the fingerprint that decides reuse)."""

    camera_model: str = "SIMPLE_RADIAL"
    """COLMAP camera model estimated before undistortion (SIMPLE_RADIAL, OPENCV, ...)."""
    single_camera: bool = True
    """One shared camera (intrinsics) when all photos have the same size."""
    max_image_size: int = 1600
    """Longest side of the images SIFT sees (COLMAP's 3200 is slow on a CPU)."""
    max_features: int = 8192
    """SIFT features per photo."""
    matcher: Matcher = "exhaustive"
    """exhaustive (every pair), sequential (neighbours in name order) or vocabtree (nearest photos by
    the vocabulary tree --vocab-tree)."""
    sequential_overlap: int = 10
    """Photos after each one that the sequential matcher pairs it with."""
    vocab_tree: Path | None = None
    """A COLMAP vocabulary-tree file, for the vocabtree matcher."""
    gpu: str = "auto"
    """CUDA SIFT and matching: auto (when pycolmap was built with CUDA), cpu or cuda."""
    masks: Path | None = None
    """A folder of masks for feature extraction (aarmvs.io.masks.find_mask: NAME.png, NAME or by
    number; nonzero = keep); unset: the photo folder's masks/ if present."""
    num_sources: int = 10
    """Source views per reference view in pair.txt."""

    def validate(self) -> SfmOptions:
        """These options, checked (reads nothing but file existence); raises :class:`AarmvsError`."""
        from aarmvs.io.importers.colmap import CAMERA_MODELS

        if self.camera_model not in CAMERA_MODELS:
            raise AarmvsError(f"unknown camera model {self.camera_model!r}: choose one of {', '.join(CAMERA_MODELS)}")
        if self.max_image_size < 64:
            raise AarmvsError(f"--sfm-max-image-size must be at least 64, got {self.max_image_size}")
        if self.max_features < 64:
            raise AarmvsError(f"--sfm-max-features must be at least 64, got {self.max_features}")
        if self.matcher not in ("exhaustive", "sequential", "vocabtree"):
            raise AarmvsError(f"--matcher must be exhaustive, sequential or vocabtree, got {self.matcher!r}")
        if self.sequential_overlap < 1:
            raise AarmvsError(f"--sequential-overlap must be at least 1, got {self.sequential_overlap}")
        if self.matcher == "vocabtree" and (self.vocab_tree is None or not Path(self.vocab_tree).is_file()):
            raise AarmvsError(f"--matcher vocabtree needs --vocab-tree FILE (got {self.vocab_tree})")
        if self.gpu not in ("auto", "cpu", "cuda"):
            raise AarmvsError(f"--sfm-gpu must be auto, cpu or cuda, got {self.gpu!r}")
        if self.masks is not None and not Path(self.masks).is_dir():
            raise AarmvsError(f"{self.masks}: mask folder does not exist")
        if self.num_sources < 1:
            raise AarmvsError(f"--num-sources must be at least 1, got {self.num_sources}")
        return self

    def to_dict(self) -> dict:
        """JSON-ready values."""
        values = asdict(self)
        for key in ("vocab_tree", "masks"):
            values[key] = str(values[key]) if values[key] is not None else None
        return values
