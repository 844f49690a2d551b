"""Where the missing surface goes: recall of the fused cloud, class by class, on the acceptance scenes.

    .venv/bin/python benchmarks/bench_recall.py depths --seeds 1 2 3 --num-depths 128 64 [-o OUT]
    .venv/bin/python benchmarks/bench_recall.py analyse --seeds 1 2 3 --num-depths 128 64 [--settings I ...] [-o OUT]
    .venv/bin/python benchmarks/bench_recall.py table [-o OUT]
    .venv/bin/python benchmarks/bench_recall.py cost --seeds 1 --num-depths 32 64 128

The scenes are ``bench_refinement.py``'s (9 views at 640x512, exact ground truth; network input
320x256, N=5, DTU weights) with one depth range for every D: ``interval scale = 192 / D`` (D=128 at
1.5, the acceptance setting; D=64 at 3.0; D=32 at 6.0). ``depths`` runs the network once per (seed, D)
and keeps everything fusion may use: the refined depth (``parabola``), the winner-take-all depth
(``--refine none``), the winner's probability (the authors' confidence) and the window probability of
the winner and its neighbours (:mod:`aarmvs.model.streaming`), in ``OUT/seed<N>/D<D>/``. Finished
views are kept. ``analyse`` (filtering, fusion and evaluation only, seconds per setting) scores every fusion setting
(:data:`SETTINGS`, or ``--settings``) into ``OUT/seed<N>/D<D>/recall/<setting>.json`` and classes
every missed ground-truth point of the ``--classify`` settings (:func:`miss_classes`); ``table``
prints the markdown tables of docs/pipeline.md from what is there; ``cost`` measures the depth
stage's fixed and per-hypothesis seconds (as the plan line does) and prints the scene's time at each D.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from aarmvs.pipeline.fusion.options import AUTHORS_LEVELS
from bench_refinement import ensure_scene

RANGE_STEPS = 192.0  # D x interval scale: the same depth range for every D
NUM_VIEWS, NETWORK_INPUT = 5, (320, 256)
MAPS = ("depth_parabola", "depth_none")


def depth_options(num_depths: int, refine: str = "parabola"):
    from aarmvs.pipeline.depth.options import DepthOptions

    return DepthOptions.from_values(dict(weights="dtu", num_views=NUM_VIEWS, num_depths=num_depths,
                                         interval_scale=RANGE_STEPS / num_depths, max_size=NETWORK_INPUT,
                                         refine=refine, device="cpu", dtype="fp32"))


def compute_depths(scene_root: Path, out: Path, num_depths: int, reverse: bool = False) -> None:
    """One network run per view: refined and winner-take-all depth with the winner's and the window's
    probability (``out/depth_parabola``, ``out/depth_none``, ``out/window_confidence``). Views another
    process has claimed are left to it; ``reverse`` takes the views from the last."""
    from aarmvs.io.layout import OutputLayout
    from aarmvs.io.pfm import write_pfm
    from aarmvs.io.scene import read_scene
    from aarmvs.pipeline.depth.outputs import write_pairs_for, write_view_outputs
    from aarmvs.pipeline.depth.predictor import build_predictor
    from aarmvs.pipeline.depth.prepare import ViewLoader
    from aarmvs.pipeline.depth.previous import save_settings
    from aarmvs.pipeline.depth.views import plan_views, reference_views
    from aarmvs.pipeline.depth.fingerprint import read_fingerprint, view_fingerprint, weights_digest, write_fingerprint

    scene = read_scene(scene_root)
    options = depth_options(num_depths)
    targets = {name: OutputLayout(out / name) for name in MAPS}
    window = out / "window_confidence"
    ids = reference_views(scene, options)
    plan = plan_views(scene, ids, options, check_inputs=False)
    weights = weights_digest(options.weights)
    records = {name: {v: view_fingerprint(scene, plan.sets[v], depth_options(num_depths, name.split("_")[1]).fingerprint(),
                                          weights) for v in ids} for name in MAPS}
    adopt_unrecorded(targets, records, window)
    todo = [v for v in ids if not ((window / f"{v:08d}.pfm").is_file() and all(
        read_fingerprint(t, v) == records[name][v] and t.is_finished(v) for name, t in targets.items()))]
    for name, target in targets.items():
        save_settings(target.settings, {"depth": depth_options(num_depths, name.split("_")[1]).fingerprint()})
        write_pairs_for(target, scene)
    if not todo:
        return
    window.mkdir(parents=True, exist_ok=True)
    predictor = build_predictor(options)
    if reverse:
        todo.reverse()
    with ViewLoader(scene, options.prepare, keep=2 * options.num_views + 2) as loader:
        for ref_id in todo:
            claim = window / f"{ref_id:08d}.claim"  # a second process on the same set takes other views
            try:
                claim.touch(exist_ok=False)
            except FileExistsError:
                continue
            start = time.perf_counter()
            hypotheses = plan.hypotheses[ref_id]
            views = [loader.get(v) for v in plan.sets[ref_id]]
            result = predictor.infer(views, hypotheses)
            confidence = result["confidence"][0].float().cpu().numpy()
            maps = {"depth_parabola": result["depth"][0].float().cpu().numpy(),
                    "depth_none": np.asarray(hypotheses, dtype=np.float32)[result["index"][0].cpu().numpy()]}
            write_pfm(window / f"{ref_id:08d}.pfm", result["window_confidence"][0].float().cpu().numpy())
            for name, depth in maps.items():
                write_view_outputs(targets[name], views[0], depth, confidence, hypotheses, options.colormap)
                write_fingerprint(targets[name], ref_id, records[name][ref_id])  # last: the view is whole
            claim.unlink()
            print(f"  {out} view {ref_id}: {time.perf_counter() - start:.1f} s", flush=True)


def sweep_costs(scene_root: Path, counts: list[int]) -> dict:
    """The depth stage's measured cost on one view set (:func:`aarmvs.pipeline.run.plan.probe_rate`, as
    the plan line measures it; process CPU seconds beside wall seconds) and, from it, the seconds of
    the scene's views at each D of ``counts``."""
    from aarmvs.io.scene import read_scene
    from aarmvs.pipeline.depth.predictor import build_predictor
    from aarmvs.pipeline.depth.views import plan_views, reference_views
    from aarmvs.pipeline.run.plan import distinct_images, probe_rate

    scene = read_scene(scene_root)
    options = depth_options(max(counts))
    predictor = build_predictor(options)
    ids = reference_views(scene, options)
    plan = plan_views(scene, ids, options, check_inputs=False)
    cpu, wall = time.process_time(), time.perf_counter()
    rate = probe_rate(predictor, scene, plan.sets[ids[0]], plan.hypotheses[ids[0]], options)
    cpu, wall = time.process_time() - cpu, time.perf_counter() - wall
    images = distinct_images(plan, ids)
    seconds = {d: rate.estimate(images, len(ids), d) for d in counts}
    return {"per_image": rate.per_image, "per_view": rate.per_view, "per_hypothesis": rate.per_hypothesis,
            "probe_cpu_over_wall": cpu / wall, "seconds": seconds}


def adopt_unrecorded(targets: dict, records: dict, window: Path) -> None:
    """Views whose maps were written without a fingerprint (by this benchmark before it recorded them)
    get today's record, when the folder's saved settings are today's and every map is there."""
    from aarmvs.pipeline.depth.fingerprint import write_fingerprint
    from aarmvs.pipeline.depth.previous import load_settings

    for name, target in targets.items():
        views = records[name]
        first = next(iter(views.values()))
        if load_settings(target.settings) != {"depth": first["depth"]}:
            continue
        for view_id, record in views.items():
            whole = target.depth(view_id).is_file() and target.confidence(view_id).is_file() and \
                (window / f"{view_id:08d}.pfm").is_file() and not (window / f"{view_id:08d}.claim").exists()
            if whole and not target.fingerprint(view_id).is_file():
                write_fingerprint(target, view_id, record)


# Fusion settings ----------------------------------------------------------------------------------------
PAPER_THRESHOLDS = dict(pixel_factor=0.25, depth_factor=1.0 / 1300.0)


@dataclass(frozen=True)
class Setting:
    """One way to filter and fuse a (seed, D) set: which depth maps, which confidence, which fusion
    options over the ``dtu`` preset's."""

    name: str
    refine: str = "parabola"
    confidence: str = "winner"
    fusion: dict = field(default_factory=dict)


#: The rule before levels 0 and 1-within-3x: level 1 within the tightest factors, no level 0.
BEFORE = dict(levels=tuple(range(1, 11)), level_one_factor=1.0)

def untextured(confidence: float) -> dict:
    """Level 0 at ``confidence`` without the texture test (as level 0 was before it)."""
    return {"level_zero_confidence": confidence, "level_zero_contrast": 0.0}


SETTINGS = [
    Setting("the authors (none, paper thresholds, levels 2-10)", "none", "winner",
            {**PAPER_THRESHOLDS, "levels": AUTHORS_LEVELS}),
    Setting("default before (parabola, thresholds follow D, level 1 unopposed, winner's probability 0.3)",
            fusion=BEFORE),
    Setting("no confidence test", fusion={**BEFORE, "confidence_threshold": 0.0}),
    Setting("window probability 0.3", confidence="window", fusion=BEFORE),
    Setting("window probability 0.5", confidence="window", fusion={**BEFORE, "confidence_threshold": 0.5}),
    Setting("measured thresholds x2", fusion={**BEFORE, "thresholds": "measured", "error_multiple": 2.0}),
    Setting("measured thresholds x3", fusion={**BEFORE, "thresholds": "measured", "error_multiple": 3.0}),
    Setting("measured thresholds x4", fusion={**BEFORE, "thresholds": "measured", "error_multiple": 4.0}),
    Setting("window 0.3 + measured x3", confidence="window",
            fusion={**BEFORE, "thresholds": "measured", "error_multiple": 3.0}),
    Setting("level 1 within 3x the factors", fusion={"levels": BEFORE["levels"], "level_one_factor": 3.0}),
    Setting("level 0 at confidence 0.5", fusion=untextured(0.5)),
    Setting("level 0 at 0.5 + level 1 within 3x", fusion={**untextured(0.5), "level_one_factor": 3.0}),
    Setting("level 0 at 0.6 + level 1 within 3x", fusion={**untextured(0.6), "level_one_factor": 3.0}),
    Setting("level 0 at 0.4 + level 1 within 3x", fusion={**untextured(0.4), "level_one_factor": 3.0}),
    Setting("window probability, level 0 at 0.9 + level 1 within 3x", confidence="window",
            fusion={**untextured(0.9), "level_one_factor": 3.0}),
    Setting("level 0 at 0.5 + level 1 within 3x + measured x3",
            fusion={**untextured(0.5), "thresholds": "measured", "error_multiple": 3.0, "level_one_factor": 3.0}),
    Setting("level 0 at confidence 0.7 (the default before the texture test)", fusion=untextured(0.7)),
    Setting("default (level 0 at confidence 0.5 where the image is textured)"),
    Setting("level 0 at 0.4 where textured", fusion={"level_zero_confidence": 0.4, "level_zero_contrast": 1.0}),
    Setting("level 0 at 0.7 where textured", fusion={"level_zero_confidence": 0.7, "level_zero_contrast": 1.0}),
    Setting("level 0 at 0.5 where textured at 2 grey levels",
            fusion={"level_zero_confidence": 0.5, "level_zero_contrast": 2.0}),
]

CLASSIFIED = [SETTINGS[1].name, SETTINGS[17].name]


def load_maps(out: Path, setting: Setting):
    """The depth outputs of ``setting`` (depth maps, confidences, cameras, images, resolutions)."""
    import torch

    from aarmvs.io.pfm import read_pfm
    from aarmvs.io.layout import OutputLayout
    from aarmvs.pipeline.run.reconstruct import load_depth_outputs

    outputs = OutputLayout(out / f"depth_{setting.refine}")
    ids = sorted(int(p.stem) for p in outputs.depth_dir.glob("*.pfm"))
    depths, confidences, cameras, images, resolutions = load_depth_outputs(outputs, ids, torch.device("cpu"),
                                                                           setting.refine)
    if setting.confidence == "window":
        confidences = {v: torch.from_numpy(np.ascontiguousarray(read_pfm(out / "window_confidence" / f"{v:08d}.pfm"),
                                                                dtype=np.float32)) for v in ids}
    return depths, confidences, cameras, images, resolutions


def fuse(scene, out: Path, setting: Setting):
    """The fusion result of ``setting`` and the cameras it used."""
    from aarmvs.pipeline.fusion.fuse import fuse_scene
    from aarmvs.pipeline.run.presets import preset_fusion_options, with_overrides

    depths, confidences, cameras, images, resolutions = load_maps(out, setting)
    options = with_overrides(preset_fusion_options("dtu"), setting.fusion).validate()
    pairs = {ref: [src for src, _ in sources] for ref, sources in scene.pairs.items()}
    result = fuse_scene(depths, confidences, cameras, images, pairs, options, progress=False, resolutions=resolutions)
    return result, (depths, cameras, resolutions, options)


# Ground truth -------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Truth:
    """The thinned ground-truth points (what recall counts), their normals, tau, and per view the
    ground-truth depth at the network resolution."""

    points: np.ndarray
    normals: np.ndarray
    tau: float
    depths: dict


def load_truth(scene_root: Path, ids: list[int]) -> Truth:
    from scipy.spatial import cKDTree

    from aarmvs.evaluation.pointcloud import voxel_downsample
    from aarmvs.io.pfm import read_pfm
    from aarmvs.io.ply import read_ply

    full = {v: np.asarray(read_pfm(scene_root / "gt" / "depth" / f"{v:08d}.pfm"), dtype=np.float64) for v in ids}
    values = np.concatenate([d[np.isfinite(d) & (d > 0)] for d in full.values()])
    tau = 0.01 * float(np.median(values))
    cloud = read_ply(scene_root / "gt" / "points.ply")
    points = voxel_downsample(np.asarray(cloud.points, dtype=np.float64), tau / 2)[0]
    _, nearest = cKDTree(cloud.points).query(points, k=1)
    normals = np.asarray(cloud.normals, dtype=np.float64)[nearest]
    # The network input is the image at half size (mvsnet convention): its pixel centres are the
    # ground truth's even pixel centres.
    return Truth(points, normals, tau, {v: d[::2, ::2] for v, d in full.items()})


def score(result, truth: Truth) -> dict:
    """Thinned precision, recall and F (both clouds voxel-thinned at tau/2) and the recall distances."""
    from aarmvs.evaluation.pointcloud import nearest_distances, voxel_downsample

    predicted = voxel_downsample(np.asarray(result.points, dtype=np.float64), truth.tau / 2)[0]
    precision = float(np.mean(nearest_distances(predicted, truth.points, truth.tau) < truth.tau))
    distances = nearest_distances(truth.points, predicted, truth.tau)
    recall = float(np.mean(distances < truth.tau))
    fscore = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    return {"precision": precision, "recall": recall, "fscore": fscore, "points": int(len(result.points)),
            "missed": distances >= truth.tau}


# Classes of missed points -------------------------------------------------------------------------------
#: Per view and pixel, how far the pixel got (smaller is further); a missed point takes the best over
#: the views that see it.
STAGES = {
    0: "kept, its point near the truth (counted missed by sampling)",
    1: "kept, but moved beyond tau by fusion's averaging",
    2: "depth right, removed by the geometric check: two or more sources agree, not enough at any level",
    3: "depth right, removed by the geometric check: one source agrees (opposed, or beyond level 1)",
    4: "depth right, removed by the geometric check: no source agrees within the loosest level",
    5: "depth right, removed by the confidence test only",
    6: "depth right, removed by the confidence test and the geometric check",
    7: "seen, but its pixels' depth wrong beyond tau",
}
UNSEEN = "seen by no view at the network's resolution"
BORDER_PIXELS, GRAZING_DEGREES = 16, 70.0


def pixel_stages(view: int, result, maps, truth: Truth, pairs: dict) -> np.ndarray:
    """``(H, W)`` stage per pixel of ``view`` (:data:`STAGES`)."""
    import torch

    from aarmvs.pipeline.fusion.filtering import (
        consistency_for_sources, depth_samples, reproject, required_levels, resolution_thresholds, stack_sources,
    )
    from aarmvs.pipeline.fusion.fuse import source_ids

    depths, cameras, resolutions, options = maps
    depth, camera, masks = depths[view], cameras[view], result.masks[view]
    right = np.abs(depth.numpy() - truth.depths[view]) < truth.tau
    # The fused depth of the kept pixels, from their points (row-major order of the final mask).
    kept = result.points[result.point_views == view].astype(np.float64)
    fused = np.zeros(depth.shape)
    fused[masks.final] = (kept @ camera.R.T + camera.t)[:, 2]
    fused_right = np.abs(fused - truth.depths[view]) < truth.tau
    sources = source_ids(view, pairs, depths, options.max_sources)
    stack = stack_sources([depth_samples(depths[s]) for s in sources], [cameras[s] for s in sources])
    # The factors fusion applied (the resolution rule, then the measured scale where asked).
    applied = consistency_for_sources(depth, camera, stack, options,
                                      resolution_thresholds(options, resolutions[view], depth)).thresholds
    trip = reproject(depth, camera, stack)
    required = torch.where(trip.valid, required_levels(trip.pixel_error, trip.relative_depth_error, applied),
                           torch.inf)
    agree = (required < max(options.levels)).sum(0).numpy()
    stage = np.full(depth.shape, 7, dtype=np.int8)
    photometric, geometric, final = masks.photometric, masks.geometric, masks.final
    stage[right & ~photometric & ~geometric] = 6
    stage[right & ~photometric & geometric] = 5
    failed = right & photometric & ~geometric
    stage[failed & (agree == 0)] = 4
    stage[failed & (agree == 1)] = 3
    stage[failed & (agree >= 2)] = 2
    stage[final & ~fused_right] = 1
    stage[final & fused_right] = 0
    return stage


def miss_classes(result, maps, truth: Truth, missed: np.ndarray, pairs: dict) -> dict:
    """Every missed ground-truth point in one class, with the share of them near a border / grazing.

    A view sees a point when the point projects inside it and the ground-truth depth at the nearest
    pixel (network resolution) is within tau of the point's depth. The point's class is the furthest
    stage (:data:`STAGES`) any seeing view's pixel reached, or :data:`UNSEEN`. It is *near a border*
    when it lies within :data:`BORDER_PIXELS` network pixels of the frame in every view that sees it,
    and *grazing* when every such view looks at it more than :data:`GRAZING_DEGREES` from its normal;
    ``two_views_one_right``: the share seen by exactly two views, one of them with a right depth.
    """
    depths, cameras, _, _ = maps
    points = truth.points[missed]
    normals = truth.normals[missed]
    best = np.full(len(points), 99, dtype=np.int16)
    seeing = np.zeros(len(points), dtype=np.int16)  # views that see the point ...
    right_in = np.zeros(len(points), dtype=np.int16)  # ... and of those, views whose depth there is right
    all_border = np.ones(len(points), dtype=bool)
    all_grazing = np.ones(len(points), dtype=bool)
    for view in sorted(depths):
        camera = cameras[view]
        stage = pixel_stages(view, result, maps, truth, pairs)
        local = points @ camera.R.T + camera.t
        z = local[:, 2]
        uv = local @ camera.K.T
        with np.errstate(divide="ignore", invalid="ignore"):
            col, row = np.round(uv[:, 0] / z), np.round(uv[:, 1] / z)
        inside = (z > 0) & (col >= 0) & (row >= 0) & (col < camera.width) & (row < camera.height)
        seen = np.zeros(len(points), dtype=bool)
        r, c = row[inside].astype(int), col[inside].astype(int)
        seen[inside] = np.abs(truth.depths[view][r, c] - z[inside]) < truth.tau
        r, c = row[seen].astype(int), col[seen].astype(int)
        best[seen] = np.minimum(best[seen], stage[r, c])
        seeing[seen] += 1
        right = np.abs(depths[view].numpy()[r, c] - truth.depths[view][r, c]) < truth.tau
        right_in[np.flatnonzero(seen)[right]] += 1
        border = np.minimum.reduce([c, r, camera.width - 1 - c, camera.height - 1 - r]) < BORDER_PIXELS
        ray = points[seen] - camera.center
        cosine = np.abs(np.einsum("ij,ij->i", ray, normals[seen])) / np.linalg.norm(ray, axis=1)
        grazing = cosine < np.cos(np.radians(GRAZING_DEGREES))
        all_border[seen] &= border
        all_grazing[seen] &= grazing
    classes = {}
    total = len(truth.points)
    for key, name in [(99, UNSEEN), *STAGES.items()]:
        members = best == key
        count = int(members.sum())
        classes[name] = {"of_all": count / total, "of_missed": count / max(1, len(points)),
                         "border": float(all_border[members].mean()) if count else 0.0,
                         "grazing": float(all_grazing[members].mean()) if count else 0.0,
                         "two_views_one_right": float(np.mean((seeing[members] == 2) & (right_in[members] == 1)))
                         if count else 0.0}
    return classes


def analyse(scene_root: Path, out: Path, settings: list[Setting], classify: set[str]) -> dict:
    """Scores of every setting on one (seed, D) set, and the missed points' classes of ``classify``."""
    from aarmvs.io.scene import read_scene

    scene = read_scene(scene_root)
    pairs = {ref: [src for src, _ in sources] for ref, sources in scene.pairs.items()}
    truth = None
    rows = {}
    for setting in settings:
        start = time.perf_counter()
        result, maps = fuse(scene, out, setting)
        truth = truth or load_truth(scene_root, sorted(maps[0]))
        scores = score(result, truth)
        missed = scores.pop("missed")
        factors = [result.stats[v] for v in sorted(result.stats)]
        scores["factors"] = {"pixel": [min(f.pixel_factor[0] for f in factors), max(f.pixel_factor[1] for f in factors)],
                             "depth": [min(f.depth_factor[0] for f in factors), max(f.depth_factor[1] for f in factors)]}
        if setting.name in classify:
            scores["classes"] = miss_classes(result, maps, truth, missed, pairs)
        rows[setting.name] = scores
        print(f"  {out}: {setting.name}: P {100 * scores['precision']:.1f} R {100 * scores['recall']:.1f} "
              f"F {100 * scores['fscore']:.2f} ({time.perf_counter() - start:.1f} s)", flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("command", choices=("depths", "analyse", "table", "cost"))
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3], help="scene seeds")
    parser.add_argument("--num-depths", type=int, nargs="+", default=[128, 64], help="hypothesis counts D")
    parser.add_argument("--settings", type=int, nargs="+", help="only these settings (positions in SETTINGS; default: all)")
    parser.add_argument("--classify", nargs="+", default=CLASSIFIED,
                        help="settings whose missed points are classed")
    parser.add_argument("--reverse", action="store_true", help="depths: compute the views from the last")
    parser.add_argument("-o", "--output", type=Path, default=Path("bench_output/recall"), help="output folder")
    args = parser.parse_args()
    if args.command == "table":
        print(markdown_tables(args.output))
        return
    if args.command == "cost":
        scene_root = ensure_scene(args.output / f"seed{args.seeds[0]}" / "scene", args.seeds[0])
        costs = sweep_costs(scene_root, sorted(args.num_depths))
        print(json.dumps(costs, indent=2))
        return
    settings = [s for i, s in enumerate(SETTINGS) if args.settings is None or i in args.settings]
    for num_depths in args.num_depths:
        for seed in args.seeds:
            scene_root = ensure_scene(args.output / f"seed{seed}" / "scene", seed)
            out = args.output / f"seed{seed}" / f"D{num_depths}"
            if args.command == "depths":
                compute_depths(scene_root, out, num_depths, args.reverse)
                continue
            positions = {s.name: i for i, s in enumerate(SETTINGS)}
            for name, row in analyse(scene_root, out, settings, set(args.classify)).items():
                path = out / "recall" / f"{positions[name]:02d}.json"
                path.parent.mkdir(exist_ok=True)
                path.write_text(json.dumps({name: row}, indent=2) + "\n")
    if args.command == "analyse":
        print(markdown_tables(args.output))


def markdown_tables(output: Path) -> str:
    """The F-score table (settings x seeds x D) and the missed points' classes of every classified setting."""
    found: dict = {}
    for path in sorted(output.glob("seed*/D*/recall/*.json")):
        key = (int(path.parent.parent.parent.name[4:]), int(path.parent.parent.name[1:]))
        found.setdefault(key, {}).update(json.loads(path.read_text()))
    if not found:
        return "(no results yet)"
    seeds = sorted({seed for seed, _ in found})
    lines = ["| D | setting | " + " | ".join(f"seed {s}: P / R / F" for s in seeds) + " | mean F |",
             "| --- | --- |" + " --- |" * (len(seeds) + 1)]
    for num_depths in sorted({d for _, d in found}, reverse=True):
        names = [s.name for s in SETTINGS if any(s.name in found.get((seed, num_depths), {}) for seed in seeds)]
        for name in names:
            cells, fscores = [], []
            for seed in seeds:
                row = found.get((seed, num_depths), {}).get(name)
                if row is None:
                    cells.append("")
                    continue
                fscores.append(100 * row["fscore"])
                cells.append(f"{100 * row['precision']:.1f} / {100 * row['recall']:.1f} / {100 * row['fscore']:.2f}")
            mean = f"{np.mean(fscores):.2f}" if len(fscores) == len(seeds) else ""
            lines.append(f"| {num_depths} | {name} | " + " | ".join(cells) + f" | {mean} |")
    for (seed, num_depths), rows in sorted(found.items()):
        for name, row in rows.items():
            if "classes" not in row:
                continue
            lines += ["", f"Missed points, seed {seed}, D={num_depths}, {name} (recall {100 * row['recall']:.1f}%):", "",
                      "| class | of all points | of the missed | near a border | grazing | seen by 2 views, right in 1 |",
                      "| --- | --- | --- | --- | --- | --- |"]
            for cls, values in row["classes"].items():
                pair = values.get("two_views_one_right")
                lines.append(f"| {cls} | {100 * values['of_all']:.2f}% | {100 * values['of_missed']:.1f}% | "
                             f"{100 * values['border']:.0f}% | {100 * values['grazing']:.0f}% | "
                             f"{'' if pair is None else f'{100 * pair:.0f}%'} |")
    return "\n".join(lines)

if __name__ == "__main__":
    main()
