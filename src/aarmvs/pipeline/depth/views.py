"""Which views the depth stage computes, with which sources and hypotheses: checked once, up front.

:func:`plan_views` is called at the command's boundary (``aarmvs depth``, ``reconstruct``) before any
output changes; it checks every reference's view set (sources in pair.txt that exist, one image size
per set, images that decode, the checks of :mod:`aarmvs.pipeline.depth.preflight`) and computes each
reference's depth hypotheses once. The stage and its
workers then take the :class:`ViewPlan` as it is.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from aarmvs.errors import AarmvsError
from aarmvs.io.images import check_image_file
from aarmvs.io.scene import Scene
from aarmvs.pipeline.depth.options import DepthOptions
from aarmvs.pipeline.depth.preflight import check_depth_inputs
from aarmvs.pipeline.depth.sweep import sweep_hypotheses


def reference_views(scene: Scene, options: DepthOptions) -> list[int]:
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


def view_set(scene: Scene, ref_id: int, num_views: int) -> list[int]:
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


def check_view_set_sizes(scene: Scene, view_ids: Sequence[int]) -> None:
    """Raises :class:`AarmvsError` when the views of one set have images of different sizes."""
    sizes = {view_id: (scene.views[view_id].camera.width, scene.views[view_id].camera.height) for view_id in view_ids}
    if len(set(sizes.values())) > 1:
        listing = ", ".join(f"view {view_id}: {w}x{h}" for view_id, (w, h) in sizes.items())
        raise AarmvsError(
            f"{scene.root}: the views of reference {view_ids[0]} have images of different sizes ({listing}); "
            "resize them to one size"
        )


@dataclass(frozen=True)
class ViewPlan:
    """The reference views of a run in order, each one's view set (reference first) and hypotheses."""

    ids: tuple[int, ...]
    sets: dict[int, list[int]]
    hypotheses: dict[int, np.ndarray]

    def only(self, ids: Sequence[int]) -> ViewPlan:
        """The plan of a subset of the references (e.g. one rank's share, or the pending ones)."""
        return ViewPlan(tuple(ids), {v: self.sets[v] for v in ids}, {v: self.hypotheses[v] for v in ids})


def plan_views(scene: Scene, ids: Sequence[int], options: DepthOptions, check_inputs: bool = True) -> ViewPlan:
    """Everything about the views that could fail mid-run, checked before any output changes: each
    reference's view set, the sizes within it, its depth hypotheses (computed here, once), and (with
    ``check_inputs``) that every image used is whole and the checks of
    :func:`aarmvs.pipeline.depth.preflight.check_depth_inputs`."""
    sweep = options.sweep()
    sets, hypotheses = {}, {}
    for ref_id in ids:
        sets[ref_id] = view_set(scene, ref_id, options.num_views)
        check_view_set_sizes(scene, sets[ref_id])
        hypotheses[ref_id] = sweep_hypotheses(scene.views[ref_id], sweep)
    if check_inputs:
        used = sorted({view_id for views in sets.values() for view_id in views})
        for view_id in used:
            check_image_file(scene.views[view_id].image_path)
        check_depth_inputs(scene, hypotheses, used, options)
    return ViewPlan(tuple(ids), sets, hypotheses)
