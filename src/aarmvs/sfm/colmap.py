"""A folder of photos to a calibrated scene: structure from motion with pycolmap (``aarmvs sfm``).

Steps, each with its progress shown:

1. SIFT features, one photo at a time (``pycolmap.extract_features``; one shared camera when
   ``single_camera`` and every photo has the same size; masks, when given, keep features out of
   the black parts, COLMAP's ``mask_path`` convention);
2. matching: every pair (``exhaustive``), each photo with the ``retrieval_partners`` photos its
   strongest features match best (``retrieval``, :mod:`aarmvs.sfm.retrieval`, any photo order), each
   photo with its next ``sequential_overlap`` ones in name order (``sequential``, for videos and
   walks), or the nearest photos by a vocabulary tree (``vocabtree``, needs ``vocab_tree``), with
   geometric verification;
3. incremental mapping (``pycolmap.incremental_mapping``; observations reprojecting further than
   ``max_reprojection_error`` are dropped); the model with the most registered photos is kept, the
   others' photos are named, and fewer than two registered photos stop the run;
4. undistortion to pinhole cameras (``pycolmap.undistort_images``), of the masks too;
5. conversion to the MVSNet layout with the COLMAP importer (``aarmvs.io.importers.colmap``): each
   view's depth range from the 1st and 99th percentile of the depths of the sparse points it sees,
   widened by 20 %, and view selection by MVSNet's ``colmap2mvsnet`` score (every shared sparse point
   adds ``exp(-(theta - 5)^2 / (2 sigma^2))``, theta its triangulation angle in degrees, sigma 1 below
   5 degrees and 10 above).

The scene folder holds ``sparse/`` (the undistorted COLMAP model), ``images/%08d.<ext>`` (the
undistorted photos, the one full-resolution copy the depth stage reads at any ``--max-size``),
``masks/%08d.png`` (with masks), ``cams/``, ``pair.txt`` and ``sfm.json``: the photos' names,
sizes and modification times, the options, the summary, each view's photo name and depth range.
A later run with the same photos and options reuses the scene instead of running SfM again. The
work files (feature database, distorted model) are deleted once the scene is written.

pycolmap is the optional extra ``aarmvs[colmap]``.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from aarmvs.errors import AarmvsError, file_error
from aarmvs.io.atomic import atomic_folder, atomic_write_text
from aarmvs.io.images import IMAGE_SUFFIXES, image_size, write_image
from aarmvs.io.masks import find_mask, mask_image, read_mask, require_mask
from aarmvs.progress import log, progress_counter
from aarmvs.sfm.child import run_in_child
from aarmvs.sfm.options import SfmOptions
from aarmvs.sfm.plan import sfm_plan
from aarmvs.sfm.retrieval import retrieval_pairs
from aarmvs.io.importers.colmap import load_colmap
from aarmvs.io.importers.common import ImportOptions
from aarmvs.io.scene import write_scene

SFM_FILE = "sfm.json"
#: Photo pairs matched per call at least (fewer calls keep COLMAP's matching threads busy).
MATCH_CHUNK = 16


@dataclass
class SfmSummary:
    """What structure from motion found."""

    photos: int
    registered: int
    points: int
    mean_track_length: float
    reprojection_error: float
    unregistered: list[str] = field(default_factory=list)
    seconds: float = 0.0
    reused: bool = False
    stage_seconds: dict[str, float] = field(default_factory=dict)
    """Wall seconds of features, matching, mapping and the scene (undistortion and conversion), and the
    process's CPU seconds of each (``features_cpu``, ...)."""

    def describe(self) -> str:
        """The summary line (and the unregistered photos)."""
        state = "reused a finished SfM: " if self.reused else ""
        line = (f"structure from motion: {state}{self.registered}/{self.photos} photos registered, {self.points} points, "
                f"mean track length {self.mean_track_length:.2f}, reprojection error {self.reprojection_error:.2f} px"
                + ("" if self.reused else f", {self.seconds:.0f} s"))
        if self.unregistered:
            line += f"\nnot registered (left out): {', '.join(self.unregistered)}"
        return line


# Inputs ---------------------------------------------------------------------------------------------
def list_photos(folder: str | Path) -> list[Path]:
    """Image files directly inside ``folder``, sorted by name."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)


def photo_masks(photo_dir: str | Path) -> Path | None:
    """A ``masks/`` folder inside a folder of photos, if there is one."""
    candidate = Path(photo_dir) / "masks"
    return candidate if candidate.is_dir() else None


def require_pycolmap(verbose: bool = False):
    """The pycolmap module, or an AarmvsError telling how to install it; COLMAP's log kept to warnings."""
    try:
        import pycolmap
    except ImportError:
        raise AarmvsError(
            "reconstructing a folder of photos needs pycolmap for structure from motion: pip install aarmvs[colmap]"
        ) from None
    if hasattr(pycolmap, "logging"):
        pycolmap.logging.minloglevel = 0 if verbose else 1  # 1: warnings and errors only
    return pycolmap


def _file_facts(path: Path) -> list:
    status = path.stat()
    return [path.name, status.st_size, status.st_mtime_ns]


def sfm_fingerprint(photos: list[Path], options: SfmOptions) -> dict:
    """What decides the SfM result: the photos' (and masks') names, sizes and modification times, the options."""
    masks = []
    if options.masks is not None:
        masks = [_file_facts(mask) for photo in photos if (mask := find_mask(options.masks, photo.name))]
    return {"photos": [_file_facts(photo) for photo in photos], "masks": masks, "options": options.to_dict()}


def reusable_sfm(scene_dir: Path, fingerprint: dict) -> SfmSummary | None:
    """The summary of a finished SfM in ``scene_dir`` made from the same photos and options, else None."""
    try:
        saved = json.loads((Path(scene_dir) / SFM_FILE).read_text())
    except (OSError, ValueError):
        return None
    if not isinstance(saved, dict) or saved.get("fingerprint") != fingerprint or not (Path(scene_dir) / "pair.txt").is_file():
        return None  # a foreign or damaged sfm.json: the SfM runs again
    try:
        return SfmSummary(**{**saved["summary"], "reused": True})
    except (KeyError, TypeError):
        return None


# Steps -----------------------------------------------------------------------------------------------
def _device(pycolmap, options: SfmOptions):
    if options.gpu == "cuda" and not pycolmap.has_cuda:
        raise AarmvsError("--sfm-gpu cuda: this pycolmap was built without CUDA (use --sfm-gpu auto or cpu)")
    use_cuda = options.gpu == "cuda" or (options.gpu == "auto" and pycolmap.has_cuda)
    return pycolmap.Device.cuda if use_cuda else pycolmap.Device.cpu


def _same_size(photos: list[Path]) -> bool:
    return len({image_size(photo) for photo in photos}) == 1


def colmap_mask_folder(photos: list[Path], options: SfmOptions, work_dir: Path) -> Path | None:
    """Writes each photo's mask as ``work_dir/masks/NAME.png``, 0/255 (what COLMAP's ``mask_path`` expects)."""
    if options.masks is None:
        return None
    folder = work_dir / "masks"
    folder.mkdir(parents=True, exist_ok=True)
    for photo in photos:
        mask = require_mask(options.masks, photo.name)
        write_image(folder / f"{photo.name}.png", mask_image(read_mask(mask, image_size(photo))))
    return folder


def extract_features(pycolmap, database: Path, photo_dir: Path, photos: list[Path], options: SfmOptions,
                     mask_dir: Path | None, show: bool) -> None:
    """SIFT features of every photo into ``database``, as many photos per call as there are CPU cores
    (COLMAP extracts one photo per thread), so that progress shows every few photos."""
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.max_image_size = options.max_image_size
    extraction.sift.max_num_features = options.max_features
    shared = options.single_camera and _same_size(photos)
    device = _device(pycolmap, options)
    size = max(os.cpu_count() or 1, 1)
    chunks = [photos[start : start + size] for start in range(0, len(photos), size)]
    with progress_counter(len(photos), "SfM features", show, unit="photo") as bar:
        for index, chunk in enumerate(chunks):
            reader = pycolmap.ImageReaderOptions()
            reader.camera_model = options.camera_model
            if mask_dir is not None:
                reader.mask_path = str(mask_dir)
            if shared and index > 0:
                reader.existing_camera_id = 1  # the camera the first call created
            mode = pycolmap.CameraMode.SINGLE if shared else pycolmap.CameraMode.PER_IMAGE
            pycolmap.extract_features(database, photo_dir, image_names=[photo.name for photo in chunk],
                                      camera_mode=mode, reader_options=reader, extraction_options=extraction,
                                      device=device)
            bar.update(len(chunk))


def matching_pairs(names: list[str], options: SfmOptions) -> list[tuple[str, str]]:
    """The photo pairs to match that the names decide: every pair, or each photo with its next
    ``sequential_overlap`` ones (and, with ``quadratic_overlap``, those ``2^k`` places on beyond them).
    The retrieval matcher's pairs come from the features (:func:`aarmvs.sfm.retrieval.retrieval_pairs`)."""
    if options.matcher == "retrieval":
        raise ValueError("the retrieval matcher's pairs come from the features: use retrieval_pairs")
    if options.matcher != "sequential":
        return [(a, b) for i, a in enumerate(names) for b in names[i + 1 :]]
    steps = set(range(1, options.sequential_overlap + 1))
    if options.quadratic_overlap:
        steps |= {2**k for k in range(len(names).bit_length()) if 2**k > options.sequential_overlap}
    return [(a, names[i + step]) for i, a in enumerate(names) for step in sorted(steps) if i + step < len(names)]


def planned_pairs(names: list[str], options: SfmOptions) -> int:
    """How many pairs the matcher will match (for the retrieval matcher: at most; for vocabtree unknown, 0)."""
    if options.matcher == "vocabtree":
        return 0
    if options.matcher == "retrieval":
        return min(len(names) * (len(names) - 1) // 2, len(names) * options.retrieval_partners)
    return len(matching_pairs(names, options))


def match_features(pycolmap, database: Path, names: list[str], options: SfmOptions, work_dir: Path, show: bool) -> int:
    """Matches and verifies the photo pairs of the chosen matcher, in chunks of pairs (one progress step each,
    each big enough for COLMAP's matching threads to share); the number of pairs (0: the vocabulary tree's)."""
    device = _device(pycolmap, options)
    if options.matcher == "vocabtree":
        log("SfM matching (vocabulary tree)", show)
        # COLMAP aborts the process (SIGABRT) on a file that is not a vocabulary tree: run it in a child
        run_in_child(match_with_vocabulary_tree, (str(database), str(options.vocab_tree), device == pycolmap.Device.cuda),
                     Path(options.vocab_tree), "COLMAP's vocabulary-tree matching")
        return 0
    if options.matcher == "retrieval":
        pairs = retrieval_pairs(pycolmap, database, names, options.retrieval_features, options.retrieval_partners)
        log(f"SfM retrieval: {len(pairs)} of {len(names) * (len(names) - 1) // 2} pairs to match "
            f"({options.retrieval_partners} partners per photo from its {options.retrieval_features} strongest features)",
            show)
    else:
        pairs = matching_pairs(names, options)
    size = max(MATCH_CHUNK, -(-len(pairs) // 20))
    chunks = [pairs[start : start + size] for start in range(0, len(pairs), size)]
    pair_list = work_dir / "pairs.txt"
    with progress_counter(len(pairs), "SfM matching", show, unit="pair") as bar:
        for chunk in chunks:
            pair_list.write_text("".join(f"{a} {b}\n" for a, b in chunk))
            pairing = pycolmap.ImportedPairingOptions()
            pairing.match_list_path = pair_list
            pycolmap.match_image_pairs(database, pairing_options=pairing, device=device)
            bar.update(len(chunk))
    return len(pairs)


def match_with_vocabulary_tree(database: str, vocab_tree: str, cuda: bool) -> None:
    """pycolmap's vocabulary-tree matching of ``database`` (run in a child process by :func:`match_features`)."""
    import pycolmap

    pairing = pycolmap.VocabTreePairingOptions()
    pairing.vocab_tree_path = vocab_tree
    pycolmap.match_vocabtree(database, pairing_options=pairing,
                             device=pycolmap.Device.cuda if cuda else pycolmap.Device.cpu)


def map_photos(pycolmap, database: Path, photo_dir: Path, sparse_root: Path, photos: int, options: SfmOptions,
               show: bool):
    """Incremental mapping with a bar over registered photos; the largest model."""
    sparse_root.mkdir(parents=True, exist_ok=True)
    mapping = pycolmap.IncrementalPipelineOptions()
    mapping.mapper.filter_max_reproj_error = options.max_reprojection_error
    with progress_counter(photos, "SfM registration", show, unit="photo") as bar:
        bar.update(2)  # the initial pair; each further registered photo calls back
        models = pycolmap.incremental_mapping(database, photo_dir, sparse_root, options=mapping,
                                              next_image_callback=lambda: bar.update(1))
    if not models:
        raise AarmvsError(f"{photo_dir}: structure from motion registered no photos; "
                          "the photos need more overlap and texture")
    index, best = max(models.items(), key=lambda item: item[1].num_reg_images())
    return sparse_root / str(index), best


def summarize(model, photos: list[Path], seconds: float) -> SfmSummary:
    """The summary of a reconstruction (``pycolmap.Reconstruction``)."""
    registered = {image.name for image in model.images.values() if image.has_pose}
    return SfmSummary(
        photos=len(photos), registered=len(registered), points=int(model.num_points3D()),
        mean_track_length=float(model.compute_mean_track_length()),
        reprojection_error=float(model.compute_mean_reprojection_error()),
        unregistered=[photo.name for photo in photos if photo.name not in registered], seconds=seconds,
    )


def observation_errors(model) -> np.ndarray:
    """How far each observation of a ``pycolmap.Reconstruction``'s points reprojects from its feature (pixels)."""
    errors = []
    for point in model.points3D.values():
        for element in point.track.elements:
            image = model.images[element.image_id]
            projected = model.cameras[image.camera_id].img_from_cam(image.cam_from_world() * point.xyz)
            errors.append(np.linalg.norm(np.asarray(projected) - image.points2D[element.point2D_idx].xy))
    return np.array(errors)


def undistort(pycolmap, photo_dir: Path, sparse_dir: Path, dense_dir: Path) -> Path:
    """Pinhole images and cameras (COLMAP layout ``images/`` + ``sparse/``) in ``dense_dir``."""
    pycolmap.undistort_images(dense_dir, sparse_dir, photo_dir, output_type="COLMAP")
    return dense_dir


def undistorted_masks(pycolmap, photos: list[Path], options: SfmOptions, sparse_dir: Path, work_dir: Path):
    """Each registered photo's mask undistorted like the photo: ``{photo name: uint8 0/255 (H, W)}``."""
    if options.masks is None:
        return {}
    staged = work_dir / "masks"  # written by colmap_mask_folder as NAME.png
    named = work_dir / "mask_images"
    named.mkdir()
    for photo in photos:
        shutil.copyfile(staged / f"{photo.name}.png", named / photo.name)
    out = work_dir / "mask_dense"
    pycolmap.undistort_images(out, sparse_dir, named, output_type="COLMAP")
    # Interpolated (and, for JPEG names, compressed) copies: above half keeps.
    return {path.name: mask_image(read_mask(path, threshold=127)) for path in sorted((out / "images").iterdir())}


def write_mvsnet_scene(scene_dir: Path, dense_dir: Path, masks: dict[str, np.ndarray], options: SfmOptions) -> list:
    """The MVSNet layout and ``sparse/`` in ``scene_dir``; per view ``(id, photo name, near, far)``."""
    scene = load_colmap(dense_dir, ImportOptions(num_sources=options.num_sources).validate())
    write_scene(scene_dir, scene)
    shutil.copytree(dense_dir / "sparse", scene_dir / "sparse")
    views = []
    for view_id in scene.view_ids:
        view = scene.views[view_id]
        name = view.image_path.name
        if name in masks:
            write_image(scene_dir / "masks" / f"{view_id:08d}.png", masks[name])
        views.append([view_id, name, float(view.depth_min), float(view.depth_max)])
    return views


@contextmanager
def _timed(stages: dict[str, float], name: str) -> Iterator[None]:
    """Records the wall seconds of the block as ``stages[name]`` and the process's CPU seconds (all threads)
    as ``stages[name + "_cpu"]``."""
    start, start_cpu = time.perf_counter(), time.process_time()
    yield
    stages[name] = time.perf_counter() - start
    stages[f"{name}_cpu"] = time.process_time() - start_cpu


# The stage ------------------------------------------------------------------------------------------------
def photos_to_scene(photo_dir: str | Path, scene_dir: str | Path, options: SfmOptions | None = None,
                    show_progress: bool = True, verbose: bool = False, depth_side: int | None = None) -> SfmSummary:
    """Runs SfM on the photos (or reuses a finished run) and writes the scene to ``scene_dir``; ``depth_side``:
    the longest side of the depth stage's input, which sizes the ``auto`` image size (:meth:`SfmOptions.sized_for`)."""
    options = options or SfmOptions()
    options.validate()
    photo_dir, scene_dir = Path(photo_dir), Path(scene_dir)
    if not photo_dir.is_dir():
        raise file_error(photo_dir, "photo folder does not exist")
    if scene_dir.exists() and any(scene_dir.iterdir()) and not (scene_dir / SFM_FILE).is_file():
        raise file_error(scene_dir, "exists and is not a scene written by aarmvs sfm; use a new or empty folder")
    photos = list_photos(photo_dir)
    if len(photos) < 2:
        raise AarmvsError(f"{photo_dir}: structure from motion needs at least two photos, found {len(photos)}")
    sizes = [image_size(photo) for photo in photos]
    largest = max(sizes, key=max)
    options = options.sized_for(len(photos), max(largest), depth_side)
    fingerprint = sfm_fingerprint(photos, options)
    reused = reusable_sfm(scene_dir, fingerprint)
    if reused is not None:
        return reused
    pycolmap = require_pycolmap(verbose)
    log(f"structure from motion on {len(photos)} photos (pycolmap)", show_progress)
    log(sfm_plan(len(photos), largest, planned_pairs([p.name for p in photos], options), options).describe(), show_progress)
    start = time.perf_counter()
    stages: dict[str, float] = {}
    with atomic_folder(scene_dir) as staging:
        work_dir = staging / "sfm_work"
        work_dir.mkdir()
        database = work_dir / "database.db"
        mask_dir = colmap_mask_folder(photos, options, work_dir)
        with _timed(stages, "features"):
            extract_features(pycolmap, database, photo_dir, photos, options, mask_dir, show_progress)
        with _timed(stages, "matching"):
            match_features(pycolmap, database, [p.name for p in photos], options, work_dir, show_progress)
        with _timed(stages, "mapping"):
            sparse_dir, model = map_photos(pycolmap, database, photo_dir, work_dir / "sparse", len(photos), options,
                                           show_progress)
        summary = summarize(model, photos, 0.0)
        if summary.registered < 2:
            raise AarmvsError(f"{photo_dir}: structure from motion registered only {summary.registered} of "
                              f"{len(photos)} photos; the photos need more overlap and texture")
        with _timed(stages, "scene"):
            dense_dir = undistort(pycolmap, photo_dir, sparse_dir, work_dir / "dense")
            masks = undistorted_masks(pycolmap, photos, options, sparse_dir, work_dir)
            views = write_mvsnet_scene(staging, dense_dir, masks, options)
        shutil.rmtree(work_dir)
        summary.seconds = time.perf_counter() - start
        summary.stage_seconds = {name: round(seconds, 1) for name, seconds in stages.items()}
        record = {"fingerprint": fingerprint, "summary": asdict(summary), "views": views,
                  "views_columns": ["id", "photo", "depth_min", "depth_max"]}
        atomic_write_text(staging / SFM_FILE, json.dumps(record, indent=2) + "\n")
    return summary
