"""Depth and confidence maps for the reference views of a scene (the ``aarmvs depth`` command).

For each reference view: the reference and its first ``N-1`` source views of pair.txt are prepared
(:mod:`aarmvs.pipeline.depth.prepare`), their features are extracted once per image and kept in a
memory-bounded cache, and the network sweeps the hypotheses. Written under the output folder, every
file atomically, with the cameras and images at the network's input resolution::

    depth/%08d.pfm  confidence/%08d.pfm  depth_png/%08d.png  confidence_png/%08d.png
    cams/%08d_cam.txt  images/%08d.png  fingerprints/%08d.json  pair.txt  settings.json

so that the output folder is itself an MVSNet-layout scene with depth maps (for fusion and
evaluation). A finished view is kept only when its fingerprint (settings, weights, images and cameras of
its view set) matches and its maps are valid (:mod:`aarmvs.pipeline.depth.fingerprint`). On the CPU
the views are shared among one single-threaded worker process per physical core
(:mod:`aarmvs.pipeline.depth.workers`; ``workers=1`` computes them in-line). When the depth settings
changed, the results of the old settings move to ``previous/<key>/`` (not deleted) and stay there until
each of their views is finished with the new ones; a rerun with the old settings brings them back.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Sequence

import numpy as np
import torch

from aarmvs.device import resolve_device
from aarmvs.errors import AarmvsError
from aarmvs.io.atomic import atomic_folder, atomic_write_text, visible_files
from aarmvs.io.cams import write_cam
from aarmvs.io.images import check_image_file, write_image
from aarmvs.io.lock import output_lock
from aarmvs.io.pairs import write_pairs
from aarmvs.io.previews import confidence_preview, depth_preview
from aarmvs.io.pfm import write_pfm
from aarmvs.io.scene import read_scene
from aarmvs.files import refuse_symlink
from aarmvs.io.manifest import check_output_folder
from aarmvs.model.weights import RELEASED, load_network
from aarmvs.io.claim import claim_output
from aarmvs.pipeline.depth.fingerprint import FINGERPRINT_DIR, check_resume, fingerprint_path, write_fingerprint
from aarmvs.pipeline.depth.options import DepthOptions, DType
from aarmvs.pipeline.depth.precision import network_dtype
from aarmvs.pipeline.depth.preflight import check_depth_inputs
from aarmvs.pipeline.depth.prepare import PreparedView, ViewLoader
from aarmvs.pipeline.depth.sweep import sweep_hypotheses
from aarmvs.pipeline.depth.workers import peak_rss_bytes, resolved_workers, run_in_workers
from aarmvs.progress import log, progress_bar

SETTINGS_FILE = "settings.json"


# Output layout ---------------------------------------------------------------------------------------
@dataclass(frozen=True)
class DepthOutputs:
    """Paths of the files the depth stage writes under ``root``."""

    root: Path

    def depth(self, view_id: int) -> Path:
        return self.root / "depth" / f"{view_id:08d}.pfm"

    def confidence(self, view_id: int) -> Path:
        return self.root / "confidence" / f"{view_id:08d}.pfm"

    def depth_png(self, view_id: int) -> Path:
        return self.root / "depth_png" / f"{view_id:08d}.png"

    def confidence_png(self, view_id: int) -> Path:
        return self.root / "confidence_png" / f"{view_id:08d}.png"

    def cam(self, view_id: int) -> Path:
        return self.root / "cams" / f"{view_id:08d}_cam.txt"

    def image(self, view_id: int) -> Path:
        return self.root / "images" / f"{view_id:08d}.png"

    @property
    def pairs(self) -> Path:
        return self.root / "pair.txt"

    @property
    def settings(self) -> Path:
        return self.root / SETTINGS_FILE

    def is_finished(self, view_id: int) -> bool:
        """Both PFMs and the view's fingerprint exist (written last, so the other files exist too); whether
        they may be resumed is :func:`aarmvs.pipeline.depth.fingerprint.check_resume`'s to say."""
        return self.depth(view_id).is_file() and self.confidence(view_id).is_file() and \
            fingerprint_path(self.root, view_id).is_file()


def load_settings(path: Path) -> dict | None:
    """The saved settings, or None when absent or unreadable (then nothing is resumed)."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def save_settings(path: Path, settings: dict) -> None:
    """Writes settings as indented JSON, atomically."""
    atomic_write_text(path, json.dumps(settings, indent=2, sort_keys=True) + "\n")


def can_resume(outputs: DepthOutputs, options: DepthOptions) -> bool:
    """True when the saved depth settings equal the current ones (finished views may be kept)."""
    saved = load_settings(outputs.settings)
    return saved is not None and saved.get("depth") == options.fingerprint()


# View sets -------------------------------------------------------------------------------------------
def reference_views(scene, options: DepthOptions) -> list[int]:
    """The reference views to compute, checked against the scene."""
    if options.ref_views is None:
        ids = [view_id for view_id in scene.pairs if view_id in scene.views] or list(scene.view_ids)
    else:
        ids = list(options.ref_views)
    missing = [view_id for view_id in ids if view_id not in scene.views]
    if missing:
        raise AarmvsError(f"{scene.root}: reference view(s) {missing} are not in the scene (it has {len(scene.views)} views)")
    if len(scene.views) < 2:
        raise AarmvsError(f"{scene.root}: multi-view stereo needs at least two views, the scene has {len(scene.views)}")
    return ids


def view_set(scene, ref_id: int, num_views: int) -> list[int]:
    """The reference followed by its first ``num_views - 1`` source views, checked."""
    sources = scene.sources(ref_id, num_views - 1)
    if not sources:
        raise AarmvsError(f"{scene.root}: view {ref_id} has no source views in pair.txt; each reference needs at least one")
    missing = [view_id for view_id in sources if view_id not in scene.views]
    if missing:
        raise AarmvsError(
            f"{scene.root}: pair.txt names source view(s) {missing} for view {ref_id}, but they have no image "
            "or cam file; fix pair.txt or add the views"
        )
    return [ref_id, *sources]


# Features ---------------------------------------------------------------------------------------------
class FeatureCache:
    """Per-image features, least recently used first out, within a memory budget in bytes."""

    def __init__(self, budget_bytes: int) -> None:
        self.budget_bytes = budget_bytes
        self._items: OrderedDict[int, torch.Tensor] = OrderedDict()
        self._bytes = 0
        self.hits = 0
        self.misses = 0

    def get(self, view_id: int) -> torch.Tensor | None:
        features = self._items.get(view_id)
        if features is None:
            self.misses += 1
            return None
        self.hits += 1
        self._items.move_to_end(view_id)
        return features

    def put(self, view_id: int, features: torch.Tensor) -> None:
        size = features.numel() * features.element_size()
        if size > self.budget_bytes:
            return
        if view_id in self._items:
            replaced = self._items.pop(view_id)
            self._bytes -= replaced.numel() * replaced.element_size()
        while self._items and self._bytes + size > self.budget_bytes:
            _, oldest = self._items.popitem(last=False)
            self._bytes -= oldest.numel() * oldest.element_size()
        self._items[view_id] = features
        self._bytes += size


class DepthPredictor:
    """The network with its feature cache: depth and confidence for one view set at a time."""

    def __init__(self, model: torch.nn.Module, device: torch.device, dtype: DType = "fp32",
                 feature_cache_mb: int = 2048) -> None:
        self.model = model.to(device).eval()
        self.device = device
        self.dtype = dtype
        self.cache = FeatureCache(feature_cache_mb * 2**20)

    def _autocast(self):
        return torch.autocast(self.device.type, dtype=torch.bfloat16, enabled=self.dtype == "bf16")

    def _features(self, view: PreparedView) -> torch.Tensor:
        cached = self.cache.get(view.view_id)
        if cached is not None:
            return cached
        image = view.image.to(self.device)[None, None]
        with self._autocast():
            features = self.model.extract_features(image)[0, 0]
        self.cache.put(view.view_id, features)
        return features

    @torch.inference_mode()
    def infer(self, views: Sequence[PreparedView], depth_values: np.ndarray) -> dict[str, torch.Tensor]:
        """The network's outputs (``depth``, ``confidence``, ``index``, each ``(1, H, W)``) for ``views[0]``."""
        features = [self._features(view) for view in views]  # cached per view: no stacked copy
        projections = torch.from_numpy(np.stack([view.camera.projection for view in views]).astype(np.float32))
        hypotheses = torch.from_numpy(np.asarray(depth_values, dtype=np.float32))[None]
        with self._autocast():
            return self.model.infer_from_view_features(
                features, projections[None].to(self.device), hypotheses.to(self.device)
            )

    def predict(self, views: Sequence[PreparedView], depth_values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Depth and confidence ``(H, W)`` float32 of ``views[0]`` with the others as sources."""
        result = self.infer(views, depth_values)
        depth = result["depth"][0].float().cpu().numpy()
        confidence = result["confidence"][0].float().cpu().numpy()
        return depth, confidence


# Writing ------------------------------------------------------------------------------------------------
def write_view_outputs(outputs: DepthOutputs, view: PreparedView, depth: np.ndarray, confidence: np.ndarray,
                       depth_values: np.ndarray, colormap: str) -> None:
    """Writes one reference view's files (each writer is atomic), the two PFMs last."""
    view_id = view.view_id
    write_image(outputs.image(view_id), view.colors)
    interval = float(depth_values[1] - depth_values[0])
    write_cam(outputs.cam(view_id), view.camera.extrinsic, view.camera.K, float(depth_values[0]), interval,
              num_depth=len(depth_values), depth_max=float(depth_values[-1]))
    write_image(outputs.depth_png(view_id), depth_preview(depth, float(depth_values[0]), float(depth_values[-1]),
                                                          colormap))
    write_image(outputs.confidence_png(view_id), confidence_preview(confidence))
    write_pfm(outputs.confidence(view_id), confidence.astype(np.float32))
    write_pfm(outputs.depth(view_id), depth.astype(np.float32))


def write_pairs_for(outputs: DepthOutputs, scene) -> None:
    """Copies the scene's pair list beside the depth maps (so the output is a scene of its own)."""
    write_pairs(outputs.pairs, scene.pairs)


# The stage ------------------------------------------------------------------------------------------------
@dataclass
class ViewResult:
    """What happened to one reference view."""

    view_id: int
    seconds: float
    skipped: bool
    depth_path: Path


@dataclass
class DepthRun:
    """The views computed (or kept) by :func:`predict_depths`: by how many workers, in how many wall-clock
    seconds, with each worker's peak memory."""

    results: list[ViewResult] = field(default_factory=list)
    workers: int = 1
    seconds: float = 0.0
    peak_bytes: list[int] = field(default_factory=list)
    recomputed: dict[str, int] = field(default_factory=dict)
    """Finished views computed again, per reason (settings, weights, images, cameras changed; invalid maps)."""

    @property
    def computed(self) -> int:
        return sum(not result.skipped for result in self.results)

    @property
    def skipped(self) -> int:
        return sum(result.skipped for result in self.results)


def check_view_set_sizes(scene, view_ids: Sequence[int]) -> None:
    """Raises :class:`AarmvsError` when the views of one set have images of different sizes."""
    sizes = {view_id: (scene.views[view_id].camera.width, scene.views[view_id].camera.height) for view_id in view_ids}
    if len(set(sizes.values())) > 1:
        listing = ", ".join(f"view {view_id}: {w}x{h}" for view_id, (w, h) in sizes.items())
        raise AarmvsError(
            f"{scene.root}: the views of reference {view_ids[0]} have images of different sizes ({listing}); "
            "resize them to one size"
        )


def predict_depths(scene, out_dir: str | Path, options: DepthOptions, predictor: DepthPredictor | None = None,
                   view_ids: Sequence[int] | None = None, resume: bool = True, show_progress: bool = True) -> DepthRun:
    """Computes and writes the depth maps of ``view_ids`` (default: the options' reference views).

    ``options`` are validated by the caller (:func:`run_depth`, or ``reconstruct`` for all its stages).
    ``resume`` keeps finished views whose fingerprint matches (false: ``--overwrite``). The caller also writes ``settings.json`` (see :func:`run_depth`).
    """
    outputs = DepthOutputs(Path(out_dir))
    ids = list(view_ids) if view_ids is not None else reference_views(scene, options)
    sets = {ref_id: view_set(scene, ref_id, options.num_views) for ref_id in ids}
    hypotheses = {ref_id: sweep_hypotheses(scene.views[ref_id], options.sweep()) for ref_id in ids}
    check = check_resume(outputs, scene, ids, sets, hypotheses, options, resume)
    todo = [view_id for view_id in ids if view_id in check.stale]
    run = DepthRun([ViewResult(v, 0.0, True, outputs.depth(v)) for v in ids if v not in todo],
                   recomputed=check.recomputed())
    if check.describe():
        log(check.describe(), show_progress)
    if not todo:
        return run
    for ids_of_set in sets.values():
        check_view_set_sizes(scene, ids_of_set)
    if predictor is None:
        predictor = build_predictor(options)
    run.workers = min(resolved_workers(options, predictor.device), len(todo))
    compute = ViewComputer(outputs, options.colormap, {v: check.records[v] for v in todo})
    started = time.perf_counter()
    if run.workers > 1:
        done = run_in_workers(scene, todo, sets, hypotheses, predictor, compute, run.workers, options.feature_cache_mb,
                              options.prepare_options(), show_progress)
        run.results.extend(ViewResult(v, seconds, False, outputs.depth(v)) for v, seconds in done.finished)
        run.peak_bytes = done.peak_bytes
        run.seconds = time.perf_counter() - started
        return run
    with ViewLoader(scene, options.prepare_options(), keep=2 * options.num_views + 2) as loader:
        for position, ref_id in enumerate(progress_bar(todo, total=len(todo), desc="depth maps", enabled=show_progress)):
            start = time.perf_counter()
            loader.prefetch(sets[ref_id])
            if position + 1 < len(todo):
                loader.prefetch(sets[todo[position + 1]])  # prepared in the background meanwhile
            compute(predictor, [loader.get(view_id) for view_id in sets[ref_id]], hypotheses[ref_id])
            run.results.append(ViewResult(ref_id, time.perf_counter() - start, False, outputs.depth(ref_id)))
    run.peak_bytes = [peak_rss_bytes()]
    run.seconds = time.perf_counter() - started
    return run


@dataclass(frozen=True)
class ViewComputer:
    """Computes one reference view and writes its files (the same code in-line and in every worker)."""

    outputs: DepthOutputs
    colormap: str
    fingerprints: dict[int, dict] = field(default_factory=dict)
    """Per view, what makes it (:mod:`aarmvs.pipeline.depth.fingerprint`), recorded after its maps."""

    def __call__(self, predictor: DepthPredictor, views: Sequence[PreparedView], depth_values: np.ndarray) -> None:
        depth, confidence = predictor.predict(views, depth_values)
        write_view_outputs(self.outputs, views[0], depth, confidence, depth_values, self.colormap)
        write_fingerprint(self.outputs.root, views[0].view_id, self.fingerprints[views[0].view_id])


def build_predictor(options: DepthOptions, device: torch.device | None = None) -> DepthPredictor:
    """Loads the weights onto the device."""
    device = device or resolve_device(options.device)
    model = load_network(options.weights, device=str(device))
    model.kernels = options.kernels
    model.refine = options.refine
    return DepthPredictor(model, device, network_dtype(options.dtype, device), options.feature_cache_mb)


def check_views(scene, ids: Sequence[int], options: DepthOptions) -> None:
    """Everything about the views that could fail mid-run, checked before any output changes: each
    reference's view set, the sizes within it, its depth hypotheses, that every image is whole, and the
    checks of :mod:`aarmvs.pipeline.depth.preflight`."""
    used, references = set(), {}
    for ref_id in ids:
        views = view_set(scene, ref_id, options.num_views)
        check_view_set_sizes(scene, views)
        references[ref_id] = sweep_hypotheses(scene.views[ref_id], options.sweep())
        used.update(views)
    for view_id in sorted(used):
        check_image_file(scene.views[view_id].image_path)
    check_depth_inputs(scene, references, used, options)


def run_depth(scene_root: str | Path, out_dir: str | Path, options: DepthOptions, overwrite: bool = False,
              show_progress: bool = True) -> DepthRun:
    """The ``aarmvs depth`` command: reads the scene, computes the depth maps, saves the settings.

    The options, the scene, the views and the weights are all checked before the output folder is
    touched, and the folder is locked for the run (:func:`aarmvs.io.lock.output_lock`).
    """
    options = options.validate()
    check_output_folder(out_dir, "depth", inputs=[scene_root, None if options.weights in RELEASED else options.weights])
    scene = read_scene(scene_root)
    outputs = DepthOutputs(Path(out_dir))
    ids = reference_views(scene, options)
    check_views(scene, ids, options)
    predictor = build_predictor(options)
    with output_lock(out_dir, "depth"):
        claim_output(outputs.root, "depth")
        refresh_output(outputs, scene, options, {"depth": options.fingerprint()}, show_progress)
        run = predict_depths(scene, out_dir, options, predictor=predictor, view_ids=ids, resume=not overwrite,
                             show_progress=show_progress)
        discard_earlier_results(outputs, ids, show_progress)
    return run


# Results of other settings ------------------------------------------------------------------------------
PREVIOUS_DIR = "previous"
#: What one set of settings produces in an output folder (reconstruct adds the fused cloud and the rest).
RESULT_ENTRIES = (FINGERPRINT_DIR, "depth", "confidence", "depth_png", "confidence_png", "cams", "images", "masks", "fused.ply",
                  "summary.json", "evaluation", SETTINGS_FILE)


def settings_key(settings: dict | None) -> str:
    """A short name for a set of depth settings (the folder name under ``previous/``)."""
    import hashlib

    if not settings or "depth" not in settings:
        return "unknown"
    text = json.dumps(settings["depth"], sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def has_depth_maps(outputs: DepthOutputs) -> bool:
    return any(visible_files(outputs.root / "depth", "*.pfm")) if (outputs.root / "depth").is_dir() else False


def move_entries(source: Path, target: Path) -> None:
    """Moves the result entries present in ``source`` into ``target`` (each one a rename)."""
    target.mkdir(parents=True, exist_ok=True)
    for name in RESULT_ENTRIES:
        if (source / name).exists():
            os.replace(source / name, target / name)


def remove_entry(path: Path) -> None:
    """Removes a file or folder if present."""
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def set_aside_results(outputs: DepthOutputs, new_settings: dict, show_progress: bool = True) -> None:
    """Settings changed: moves the finished results of the old ones to ``previous/<key>/`` instead of
    deleting them, and brings back results of the new settings kept there by an earlier run."""
    root = outputs.root
    refuse_symlink(root / PREVIOUS_DIR)  # results are moved there: never into a linked folder elsewhere
    if has_depth_maps(outputs):
        key = settings_key(load_settings(outputs.settings))
        log(f"{root}: settings changed; the results of the earlier settings are kept in "
            f"{root / PREVIOUS_DIR / key} until this run has finished", show_progress)
        with atomic_folder(root / PREVIOUS_DIR / key) as staging:
            move_entries(root, staging)
    kept = root / PREVIOUS_DIR / settings_key(new_settings)
    if kept.is_dir():
        log(f"{root}: resuming the results of these settings from {kept}", show_progress)
        for name in RESULT_ENTRIES:
            if (kept / name).exists():
                remove_entry(root / name)
        move_entries(kept, root)
        shutil.rmtree(kept)


def discard_earlier_results(outputs: DepthOutputs, ids: Sequence[int], show_progress: bool = True) -> None:
    """Drops the results of earlier settings kept in ``previous/<key>/`` once each of their views is finished
    with the new settings; a set holding views outside ``ids`` (a run on a subset) is kept."""
    previous = outputs.root / PREVIOUS_DIR
    if not previous.is_dir() or not all(outputs.is_finished(view_id) for view_id in ids):
        return
    for kept in sorted(path for path in previous.iterdir() if path.is_dir() and not path.is_symlink()):
        views = {int(path.stem) for path in visible_files(kept / "depth", "*.pfm") if path.stem.isdigit()}
        others = sorted(views - set(ids))
        if others:
            log(f"{kept}: kept, it holds the results of views {others} that this run did not compute", show_progress)
            continue
        log(f"{outputs.root}: all {len(ids)} views done; removing the results of earlier settings in {kept}",
            show_progress)
        shutil.rmtree(kept)
    if not any(previous.iterdir()):
        previous.rmdir()


def refresh_output(outputs: DepthOutputs, scene, options: DepthOptions, settings: dict,
                   show_progress: bool = True) -> None:
    """Before computing (holding the output lock): sets aside results of other settings, saves
    ``settings`` and the pair list."""
    if not can_resume(outputs, options):
        set_aside_results(outputs, {"depth": options.fingerprint()}, show_progress)
    save_settings(outputs.settings, settings)
    write_pairs_for(outputs, scene)
