"""Level 1 of the geometric test on real photos: points kept and a proxy of precision.

    .venv/bin/python benchmarks/bench_level_one.py [--scene dtu|temple] [--views IDS] [--size WxH]
        [--preset dtu|fast|...] [--num-views N] [-o OUT]

Reconstructs a few views with the ``dtu`` preset (D=512; or ``--preset``) at a small input (one
worker), then fuses the same depth maps eight ways: the authors' levels 2-10, level 1 where no source
opposes (the rule before level 0), level 1 always, level 1 within 3x the factors, that with level 0,
level 0 without the texture test at 0.7 (the default before it) and at 0.5, and the default (levels 0
and 1 where no source opposes, level 0 where the image is textured). Neither scene has a ground-truth cloud, so precision has a proxy:

- ``dtu`` (``../shared/data/dtu_scan24_mvsnet``, default views 24 and its first 7 pair sources): the
  visual hull of the 49 object masks of ``../shared/data/dtu_scan24/mask``. A point is inside when it
  falls in the mask of every view whose image it projects into (surface off the object, such as the
  table, counts as outside too); reported for all points and for those from pixels inside their own
  view's mask.
- ``temple`` (``../shared/data/middlebury_templeSR``, imported once into OUT_scene; default views
  0-7): the temple's bounding box from the dataset's README, grown by 10% on each side.

For each variant: the points, the share inside, and the points it adds to the authors' (and those
the opposition test keeps out) with their share inside. Prints a markdown table and writes
OUT/bench.json.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch

from aarmvs.cli import main as aarmvs_main
from aarmvs.io.images import read_image
from aarmvs.io.scene import read_scene
from aarmvs.io.layout import OutputLayout
from aarmvs.pipeline.fusion.fuse import fuse_scene
from aarmvs.pipeline.fusion.options import AUTHORS_LEVELS, FusionOptions
from aarmvs.pipeline.run.reconstruct import load_depth_outputs
from aarmvs.shared import shared_folder
from common import parse_ids, parse_size

BEFORE = dict(levels=tuple(range(1, 11)), level_one_factor=1.0)
VARIANTS = {
    "levels 2-10 (the authors)": dict(levels=AUTHORS_LEVELS),
    "level 1 unopposed (before)": BEFORE,
    "level 1 always": dict(BEFORE, level_one="always"),
    "level 1 within 3x": dict(BEFORE, level_one_factor=3.0),
    "levels 0 at 0.5 where textured and 1 within 3x": dict(level_one_factor=3.0),
    "level 0 at 0.7 without the texture test (the default before)": dict(level_zero_confidence=0.7,
                                                                         level_zero_contrast=0.0),
    "level 0 at 0.5 without the texture test": dict(level_zero_contrast=0.0),
    "default (level 0 at 0.5 where textured, level 1 unopposed)": {},
}
DEFAULT_VIEWS = {"dtu": "24,25,32,23,14,33,15,31", "temple": "0-7"}
#: The temple model's tight bounding box (metres, the dataset's README).
TEMPLE_BOX = (np.array([-0.073568, 0.021728, -0.012445]), np.array([0.028855, 0.181892, 0.062736]))


def mask_pixels(points: np.ndarray, camera, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(in frame, in the mask)`` per point for one full-resolution camera and its mask."""
    uv, z = camera.project(points.astype(np.float64))
    col, row = np.round(uv[:, 0]).astype(int), np.round(uv[:, 1]).astype(int)
    in_frame = (z > 0) & (col >= 0) & (row >= 0) & (col < camera.width) & (row < camera.height)
    hit = np.zeros(len(points), dtype=bool)
    hit[in_frame] = mask[row[in_frame], col[in_frame]]
    return in_frame, hit


def hull_and_own(points: np.ndarray, point_views: np.ndarray, scene, masks: dict) -> tuple[np.ndarray, np.ndarray]:
    """Per point: inside the visual hull of every mask, and inside its own view's mask."""
    inside, own = np.ones(len(points), dtype=bool), np.zeros(len(points), dtype=bool)
    for view_id, view in scene.views.items():
        in_frame, hit = mask_pixels(points, view.camera, masks[view_id])
        inside &= ~in_frame | hit
        mine = point_views == view_id
        own[mine] = hit[mine]
    return inside, own


def in_box(points: np.ndarray, box: tuple[np.ndarray, np.ndarray], margin: float = 0.1) -> np.ndarray:
    """Per point: inside the box grown by ``margin`` of its size on each side."""
    low, high = box
    grow = margin * (high - low)
    return np.all((points >= low - grow) & (points <= high + grow), axis=1)


def added_points(result, baseline, view_ids) -> np.ndarray:
    """Per point of ``result``: whether its pixel is not kept by ``baseline`` (points run view by view,
    pixels in row-major order)."""
    added = np.zeros(len(result.points), dtype=bool)
    for view_id in view_ids:
        mine = np.flatnonzero(result.point_views == view_id)
        added[mine] = ~baseline.masks[view_id].final[result.masks[view_id].final]
    return added


def share(values: np.ndarray) -> float:
    return float(values.mean()) if values.size else 0.0


def prepare_scene(name: str, output: Path) -> Path:
    """The scene folder to reconstruct (the temple is imported once into ``OUT_scene``, beside ``output``)."""
    data = shared_folder() / "data"
    if name == "dtu":
        return data / "dtu_scan24_mvsnet"
    from aarmvs.io.importers.convert import import_scene

    scene_root = output.with_name(f"{output.name}_scene")  # beside the output: it may not hold its input
    if not (scene_root / "pair.txt").is_file():
        import_scene(data / "middlebury_templeSR", scene_root)
    return scene_root


def dtu_masks(scene) -> dict[int, np.ndarray]:
    """The 49 object masks of DTU scan 24 (IDR ``mask/%03d.png``), bool at full resolution."""
    mask_dir = shared_folder() / "data" / "dtu_scan24" / "mask"
    return {v: read_image(mask_dir / f"{v:03d}.png")[..., 0] > 127 for v in scene.views}


def proxy(scene, result, masks: dict | None) -> tuple[np.ndarray, np.ndarray | None]:
    """Per point: inside (the DTU visual hull with ``masks``, else the temple's box), and from an object
    pixel (DTU only)."""
    if masks is None:
        return in_box(result.points, TEMPLE_BOX), None
    return hull_and_own(result.points, result.point_views, scene, masks)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scene", choices=sorted(DEFAULT_VIEWS), default="dtu", help="which real scene")
    parser.add_argument("--views", type=parse_ids, default=None, help="reference views (default per scene)")
    parser.add_argument("--size", type=parse_size, default="320x240", help="network input limit WxH")
    parser.add_argument("--preset", default="dtu", help="the depth stage's preset (dtu: D=512; fast: D=64)")
    parser.add_argument("--num-views", type=int, default=None, help="N, the reference and its sources (default: the preset's)")
    parser.add_argument("--device", default="cpu", help="cpu, cuda or auto")
    parser.add_argument("-o", "--output", type=Path, default=None, help="output folder (bench_output/level_one_SCENE)")
    args = parser.parse_args()
    output = args.output or Path(f"bench_output/level_one_{args.scene}")
    view_ids = sorted(args.views or parse_ids(DEFAULT_VIEWS[args.scene]))
    scene_root = prepare_scene(args.scene, output)
    code = aarmvs_main(["reconstruct", str(scene_root), "-o", str(output), "--preset", args.preset, "--quiet",
                        "--max-size", f"{args.size[0]}x{args.size[1]}", "--ref-views", ",".join(map(str, view_ids)),
                        "--workers", "1", "--device", args.device,
                        *(["--num-views", str(args.num_views)] if args.num_views else [])])
    if code != 0:
        raise SystemExit(code)

    scene = read_scene(scene_root)
    depths, confidences, cameras, images, resolutions = load_depth_outputs(
        OutputLayout(output), view_ids, torch.device("cpu"), "parabola")
    pairs = {ref: [src for src, _ in sources] for ref, sources in scene.pairs.items()}
    fused = {name: fuse_scene(depths, confidences, cameras, images, pairs,
                              FusionOptions(confidence_threshold=0.3, **changes).validate(), progress=False,
                              resolutions=resolutions)
             for name, changes in VARIANTS.items()}
    comparisons = {name: (result, fused["levels 2-10 (the authors)"]) for name, result in fused.items()}
    comparisons["kept out by the opposition test (always, not the default)"] = (
        fused["level 1 always"], fused["level 1 unopposed (before)"])
    masks = dtu_masks(scene) if args.scene == "dtu" else None
    rows = {}
    for name, (result, baseline) in comparisons.items():
        inside, own = proxy(scene, result, masks)
        own = np.ones(len(inside), dtype=bool) if own is None else own
        added = added_points(result, baseline, view_ids)
        rows[name] = {"points": int(len(result.points)), "inside": share(inside), "own": share(own),
                      "own_inside": share(inside[own]), "added": int(added.sum()),
                      "added_own": share(own[added]), "added_own_inside": share(inside[added & own])}
    (output / "bench.json").write_text(json.dumps(rows, indent=2) + "\n")
    print(markdown_table(args.scene, rows, set(fused)))


def markdown_table(scene: str, rows: dict, whole: set[str]) -> str:
    """One row per variant (and one for what the opposition test keeps out)."""
    if scene == "temple":
        lines = ["| fusion | points | inside the box | added: inside the box |", "| --- | --- | --- | --- |"]
        for name, row in rows.items():
            cells = f"{row['points']:,} | {100 * row['inside']:.2f}%" if name in whole else " |"
            added = f"{row['added']:,}: {100 * row['added_own_inside']:.2f}%" if row["added"] else ""
            lines.append(f"| {name} | {cells} | {added} |")
        return "\n".join(lines)
    lines = ["| fusion | points | inside the hull | from object pixels | of those inside the hull | "
             "added: from object pixels, of those inside |", "| --- | --- | --- | --- | --- | --- |"]
    for name, row in rows.items():
        cells = (f"{row['points']:,} | {100 * row['inside']:.2f}% | {100 * row['own']:.1f}% | "
                 f"{100 * row['own_inside']:.2f}%") if name in whole else " | | |"
        added = (f"{row['added']:,}: {100 * row['added_own']:.1f}%, {100 * row['added_own_inside']:.2f}%"
                 if row["added"] else "")
        lines.append(f"| {name} | {cells} | {added} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
