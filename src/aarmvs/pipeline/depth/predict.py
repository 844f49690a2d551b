"""The depth stage: depth and confidence maps for the reference views of a scene (``aarmvs depth``).

For each reference view: the reference and its first ``N-1`` source views of pair.txt are prepared
(:mod:`aarmvs.pipeline.depth.prepare`), their features are extracted once per image and kept in a
memory-bounded cache, and the network sweeps the hypotheses (:mod:`aarmvs.pipeline.depth.predictor`).
The files are written under the output folder (:mod:`aarmvs.io.layout`), every one atomically, with
the cameras and images at the network's input resolution, so that the output folder is itself an
MVSNet-layout scene with depth maps (for fusion and evaluation).

The parts: the views, their sets and hypotheses, checked once (:mod:`.views`); the predictor
(:mod:`.predictor`); one view's files (:mod:`.outputs`); what made each finished view, so that a rerun
keeps a view only when its fingerprint (settings, weights, images and cameras of its view set) matches
and its maps are valid (:mod:`.fingerprint`); ``settings.json`` and the results of other settings in
``previous/`` (:mod:`.previous`); the worker processes (:mod:`.workers`). On the CPU the views are
shared among one single-threaded worker process per physical core (``workers=1`` computes them
in-line).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

from aarmvs.io.claim import claim_output
from aarmvs.io.layout import OutputLayout
from aarmvs.io.lock import output_lock
from aarmvs.io.manifest import check_output_folder
from aarmvs.io.scene import Scene, read_scene
from aarmvs.model.weights import RELEASED
from aarmvs.pipeline.depth.fingerprint import ResumeCheck, check_resume
from aarmvs.pipeline.depth.options import DepthOptions
from aarmvs.pipeline.depth.outputs import ViewComputer
from aarmvs.pipeline.depth.predictor import DepthPredictor, build_predictor
from aarmvs.pipeline.depth.prepare import ViewLoader
from aarmvs.pipeline.depth.previous import discard_earlier_results, refresh_output
from aarmvs.pipeline.depth.views import ViewPlan, plan_views, reference_views
from aarmvs.pipeline.depth.workers import peak_rss_bytes, resolved_workers, run_in_workers
from aarmvs.progress import log, progress_bar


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


def predict_depths(scene: Scene, outputs: OutputLayout, options: DepthOptions, predictor: DepthPredictor,
                   plan: ViewPlan, resume: bool = True, show_progress: bool = True,
                   check: ResumeCheck | None = None) -> DepthRun:
    """Computes and writes the depth maps of the references of ``plan`` (made by :func:`plan_views`).

    ``options`` are validated by the caller (:func:`run_depth`, or ``reconstruct`` for all its stages).
    ``resume`` keeps finished views whose fingerprint matches (false: ``--overwrite``). ``check``: the
    caller's :func:`check_resume` of (at least) these views with the same ``resume``, made since the
    output last changed; without it the views are checked here. The caller also writes
    ``settings.json`` (see :func:`run_depth`).
    """
    if check is None:
        check = check_resume(outputs, scene, plan.ids, plan.sets, plan.hypotheses, options, resume)
    else:
        check = check.only(plan.ids)
    todo = [view_id for view_id in plan.ids if view_id in check.stale]
    run = DepthRun([ViewResult(v, 0.0, True, outputs.depth(v)) for v in plan.ids if v not in todo],
                   recomputed=check.recomputed())
    if check.describe():
        log(check.describe(), show_progress)
    if not todo:
        return run
    run.workers = min(resolved_workers(options, predictor.device), len(todo))
    compute = ViewComputer(outputs, options.colormap, {v: check.records[v] for v in todo})
    started = time.perf_counter()
    if run.workers > 1:
        done = run_in_workers(scene, plan.only(todo), predictor, compute, run.workers, options.feature_cache_mb,
                              options.prepare, show_progress)
        run.results.extend(ViewResult(v, seconds, False, outputs.depth(v)) for v, seconds in done.finished)
        run.peak_bytes = done.peak_bytes
        run.seconds = time.perf_counter() - started
        return run
    with ViewLoader(scene, options.prepare, keep=2 * options.num_views + 2) as loader:
        for position, ref_id in enumerate(progress_bar(todo, total=len(todo), desc="depth maps", enabled=show_progress)):
            start = time.perf_counter()
            loader.prefetch(plan.sets[ref_id])
            if position + 1 < len(todo):
                loader.prefetch(plan.sets[todo[position + 1]])  # prepared in the background meanwhile
            compute(predictor, [loader.get(view_id) for view_id in plan.sets[ref_id]], plan.hypotheses[ref_id])
            run.results.append(ViewResult(ref_id, time.perf_counter() - start, False, outputs.depth(ref_id)))
    run.peak_bytes = [peak_rss_bytes()]
    run.seconds = time.perf_counter() - started
    return run


def run_depth(scene_root: str | Path, out_dir: str | Path, options: DepthOptions, overwrite: bool = False,
              show_progress: bool = True) -> DepthRun:
    """The ``aarmvs depth`` command: reads the scene, computes the depth maps, saves the settings.

    The options (validated here, once), the scene, the views and the weights are all checked before
    the output folder is touched, and the folder is locked for the run (:func:`aarmvs.io.lock.output_lock`).
    """
    options = options.validate()
    check_output_folder(out_dir, "depth", inputs=[scene_root, None if options.weights in RELEASED else options.weights])
    scene = read_scene(scene_root)
    outputs = OutputLayout(Path(out_dir))
    plan = plan_views(scene, reference_views(scene, options), options)
    predictor = build_predictor(options)
    with output_lock(out_dir, "depth"):
        claim_output(outputs.root, "depth")
        refresh_output(outputs, scene, options, {"depth": options.fingerprint()}, show_progress)
        run = predict_depths(scene, outputs, options, predictor, plan, resume=not overwrite,
                             show_progress=show_progress)
        discard_earlier_results(outputs, plan.ids, show_progress)
    return run
