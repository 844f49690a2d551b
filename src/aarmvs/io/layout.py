"""The output folder of ``aarmvs depth`` / ``reconstruct``: every path in it, in one place.

The folder is itself an MVSNet-layout scene (``images/``, ``cams/``, ``pair.txt``, at the network's
input resolution) with the results beside it::

    depth/%08d.pfm  confidence/%08d.pfm  depth_png/%08d.png  confidence_png/%08d.png
    cams/%08d_cam.txt  images/%08d.png  fingerprints/%08d.json  pair.txt  settings.json   (aarmvs depth)
    masks/%08d.png  fused.ply  roi.json  summary.json  log.txt  evaluation/  index.html   (reconstruct)
    sfm_scene/        the scene structure from motion made of photos                       (reconstruct PHOTOS)
    previous/<key>/   the results of other settings, kept until a run with new ones finishes

Every command that writes or reads such a folder (depth, reconstruct, demo, view, mesh, export,
evaluate) takes its paths from :class:`OutputLayout`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

DEPTH_DIR = "depth"
CONFIDENCE_DIR = "confidence"
DEPTH_PREVIEW_DIR = "depth_png"
CONFIDENCE_PREVIEW_DIR = "confidence_png"
CAMS_DIR = "cams"
IMAGES_DIR = "images"
MASKS_DIR = "masks"
FINGERPRINTS_DIR = "fingerprints"
PAIRS_FILE = "pair.txt"
SETTINGS_FILE = "settings.json"
SUMMARY_FILE = "summary.json"
FUSED_CLOUD = "fused.ply"
LOG_FILE = "log.txt"
EVALUATION_DIR = "evaluation"
INDEX_PAGE = "index.html"
PREVIOUS_DIR = "previous"
SFM_SCENE_DIR = "sfm_scene"
#: The region of interest fusion kept points in (a scene may hold its own, read by the fusion's ``--roi auto``).
ROI_FILE = "roi.json"
#: What one set of settings produces in an output folder (moved to ``previous/<key>/`` as a whole).
RESULT_ENTRIES = (FINGERPRINTS_DIR, DEPTH_DIR, CONFIDENCE_DIR, DEPTH_PREVIEW_DIR, CONFIDENCE_PREVIEW_DIR, CAMS_DIR, IMAGES_DIR,
                  MASKS_DIR, FUSED_CLOUD, ROI_FILE, SUMMARY_FILE, EVALUATION_DIR, SETTINGS_FILE)
#: The evaluation's clouds coloured by error, by label.
ERROR_CLOUDS = {"error of the reconstruction": "errors_pred.ply", "error of the ground truth": "errors_gt.ply"}
#: The evaluation's report inside ``evaluation/``.
REPORT_FILE = "report.json"


def view_name(view_id: int) -> str:
    """The eight-digit stem of a view's files (``00000024``)."""
    return f"{view_id:08d}"


@dataclass(frozen=True)
class OutputLayout:
    """Paths of the files under an output folder ``root`` (nothing is read or created here)."""

    root: Path

    def __post_init__(self) -> None:
        object.__setattr__(self, "root", Path(self.root))

    # Per view.
    def depth(self, view_id: int) -> Path:
        return self.root / DEPTH_DIR / f"{view_name(view_id)}.pfm"

    def confidence(self, view_id: int) -> Path:
        return self.root / CONFIDENCE_DIR / f"{view_name(view_id)}.pfm"

    def depth_png(self, view_id: int) -> Path:
        return self.root / DEPTH_PREVIEW_DIR / f"{view_name(view_id)}.png"

    def confidence_png(self, view_id: int) -> Path:
        return self.root / CONFIDENCE_PREVIEW_DIR / f"{view_name(view_id)}.png"

    def cam(self, view_id: int) -> Path:
        return self.root / CAMS_DIR / f"{view_name(view_id)}_cam.txt"

    def image(self, view_id: int) -> Path:
        return self.root / IMAGES_DIR / f"{view_name(view_id)}.png"

    def mask(self, view_id: int) -> Path:
        return self.root / MASKS_DIR / f"{view_name(view_id)}.png"

    def fingerprint(self, view_id: int) -> Path:
        """What made the view's maps (:mod:`aarmvs.pipeline.depth.fingerprint`), written after them."""
        return self.root / FINGERPRINTS_DIR / f"{view_name(view_id)}.json"

    def is_finished(self, view_id: int) -> bool:
        """Both PFMs and the view's fingerprint exist (written last, so the view's other files exist too);
        whether they may be resumed is :func:`aarmvs.pipeline.depth.fingerprint.check_resume`'s to say."""
        return self.depth(view_id).is_file() and self.confidence(view_id).is_file() and \
            self.fingerprint(view_id).is_file()

    # Folders.
    @property
    def depth_dir(self) -> Path:
        return self.root / DEPTH_DIR

    @property
    def depth_preview_dir(self) -> Path:
        return self.root / DEPTH_PREVIEW_DIR

    @property
    def masks_dir(self) -> Path:
        return self.root / MASKS_DIR

    @property
    def evaluation(self) -> Path:
        return self.root / EVALUATION_DIR

    @property
    def sfm_scene(self) -> Path:
        """``sfm_scene/``: the scene structure from motion made of a folder of photos."""
        return self.root / SFM_SCENE_DIR

    @property
    def previous(self) -> Path:
        """``previous/``: the results of other settings, one folder per settings key."""
        return self.root / PREVIOUS_DIR

    # Whole-run files.
    @property
    def pairs(self) -> Path:
        return self.root / PAIRS_FILE

    @property
    def settings(self) -> Path:
        return self.root / SETTINGS_FILE

    @property
    def summary(self) -> Path:
        return self.root / SUMMARY_FILE

    @property
    def fused_cloud(self) -> Path:
        return self.root / FUSED_CLOUD

    @property
    def roi(self) -> Path:
        return self.root / ROI_FILE

    @property
    def log(self) -> Path:
        return self.root / LOG_FILE

    @property
    def index_page(self) -> Path:
        return self.root / INDEX_PAGE

    @property
    def report(self) -> Path:
        return self.evaluation / REPORT_FILE

    def error_clouds(self) -> dict[str, Path]:
        """The evaluation's error-coloured clouds (present or not), by label."""
        return {label: self.evaluation / name for label, name in ERROR_CLOUDS.items()}
