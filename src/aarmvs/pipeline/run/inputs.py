"""The inputs of a reconstruction beside the scene and the weights: the masks applied before fusion and the
ground truth it is evaluated against. Both are read in full by :func:`check_run_inputs` before the output
folder is touched, with the fusion levels the scene's pairs allow, so that no run fails at its end."""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from aarmvs.errors import AarmvsError
from aarmvs.io.masks import mask_image, read_mask, require_mask
from aarmvs.io.pfm import read_pfm
from aarmvs.io.ply import read_ply
from aarmvs.pipeline.depth.options import DepthOptions
from aarmvs.pipeline.depth.prepare import plan_geometry, preview_image
from aarmvs.pipeline.run.options import EvaluationOptions, ReconstructOptions


def fusion_mask_folder(scene, options: "ReconstructOptions", photos: bool) -> Path | None:
    """Where the masks applied before fusion are: ``--masks`` (for a scene; photos' masks were undistorted
    into the SfM scene), else the scene's ``masks/``, else None."""
    if options.masks is not None and not photos:
        return Path(options.masks)
    candidate = Path(scene.root) / "masks"
    return candidate if candidate.is_dir() else None


def load_view_mask(mask_dir: Path, view, options: DepthOptions) -> np.ndarray:
    """A view's mask (named like its image, :func:`aarmvs.io.masks.find_mask`) at the network resolution,
    resized and cropped like its image: bool ``(H, W)``."""
    keep = read_mask(require_mask(mask_dir, view.image_path.name), view.camera.size)
    keep = np.repeat(mask_image(keep)[..., None], 3, axis=2)
    geometry = plan_geometry(view.camera.width, view.camera.height, options.prepare)
    return preview_image(keep, geometry)[..., 0] > 127


def ground_truth_folder(scene_root: Path, options: EvaluationOptions) -> Path | None:
    """The ground truth to use: ``--gt``, else the scene's own ``gt/`` folder, else None."""
    if options.gt is not None:
        return Path(options.gt)
    candidate = Path(scene_root) / "gt"
    return candidate if candidate.is_dir() else None


def check_levels(scene, ids: Sequence[int], options: ReconstructOptions) -> None:
    """Refuses consistency levels no view can reach: each level needs that many sources with depth maps."""
    fusion = options.fusion
    most = max(min(len(scene.pairs.get(v, [])), fusion.max_sources, len(ids) - 1) for v in ids)
    if min(fusion.levels) > most:
        raise AarmvsError(f"--levels {' '.join(map(str, fusion.levels))}: a level needs that many agreeing source "
                          f"views, but here a view has at most {most} (reference views {list(ids)}, "
                          f"--max-sources {fusion.max_sources}); use levels up to {most}")


def check_ground_truth(gt: Path, ids: Sequence[int]) -> None:
    """Reads the ground truth the evaluation will use (its cloud, the depth maps and masks of ``ids``)."""
    from aarmvs.evaluation.evaluate import find_ground_truth

    truth = find_ground_truth(gt)
    if truth["cloud"] is not None:
        read_ply(truth["cloud"])
    for view_id in ids:
        for kind, suffix in (("depth", ".pfm"), ("mask", ".png")):
            if truth[kind] is not None and (truth[kind] / f"{view_id:08d}{suffix}").is_file():
                path = truth[kind] / f"{view_id:08d}{suffix}"
                read_pfm(path) if suffix == ".pfm" else read_mask(path)


def check_run_inputs(scene, scene_root: Path, ids: Sequence[int], options: ReconstructOptions, photos: bool) -> None:
    """Masks (their sizes), ground truth (whole files) and fusion levels, before the first write."""
    check_levels(scene, ids, options)
    mask_dir = fusion_mask_folder(scene, options, photos)
    if mask_dir is not None:
        for view_id in ids:
            load_view_mask(mask_dir, scene.views[view_id], options.depth)
    gt = ground_truth_folder(scene_root, options.evaluation)
    if gt is not None:
        check_ground_truth(gt, ids)
