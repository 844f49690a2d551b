"""The demo's settings (``aarmvs demo``, ``benchmarks/bench_scan24.py``): the ``fast`` preset at a small
input, and how much of DTU's object masks the fused points cover."""

from __future__ import annotations

from pathlib import Path

SYNTHETIC = dict(views=7, size=(640, 512), seed=0)
SYNTHETIC_INPUT = (160, 128)
DTU_INPUT = (160, 120)
# Views whose pair lists point mostly at one another, so eight of them make a consistent small set.
DTU_VIEWS = [0, 1, 2, 9, 10, 11, 12, 13]


def demo_options(weights: str, max_size: tuple[int, int], device: str, quiet: bool, ref_views=None):
    """The fast preset at a small input size."""
    from aarmvs.pipeline.run.presets import preset_depth_options, preset_fusion_options, with_overrides
    from aarmvs.pipeline.run.reconstruct import ReconstructOptions

    depth = with_overrides(preset_depth_options("fast"), dict(weights=weights, max_size=max_size, device=device,
                                                              ref_views=ref_views))
    return ReconstructOptions(preset="fast", depth=depth, fusion=preset_fusion_options("fast"), show_progress=not quiet)


def dtu_mask_coverage(output: Path, mask_dir: Path, view_ids, depth_options) -> dict[int, float] | None:
    """The share of each view's object mask (IDR ``mask/%03d.png``) covered by the fused points."""
    from aarmvs.geometry.camera import Camera
    from aarmvs.io.cams import read_cam
    from aarmvs.io.images import read_image
    from aarmvs.io.layout import OutputLayout
    from aarmvs.io.ply import read_ply
    from aarmvs.pipeline.depth.prepare import plan_geometry, preview_image
    from aarmvs.pipeline.run.reconstruct import mask_coverage

    if not mask_dir.is_dir():
        return None
    cameras, masks, layout = {}, {}, OutputLayout(output)
    for view_id in view_ids:
        mask = read_image(mask_dir / f"{view_id:03d}.png")
        geometry = plan_geometry(mask.shape[1], mask.shape[0], depth_options.prepare)
        masks[view_id] = preview_image(mask, geometry)[..., 0] > 127
        cam = read_cam(layout.cam(view_id))
        cameras[view_id] = Camera.from_extrinsic(cam.intrinsic, cam.extrinsic, *geometry.size)
    return mask_coverage(read_ply(layout.fused_cloud).points, cameras, masks)
