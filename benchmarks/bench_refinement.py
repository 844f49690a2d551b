"""Sub-hypothesis refinement and resolution-following fusion thresholds, on generated scenes.

    .venv/bin/python benchmarks/bench_refinement.py --seeds 1 2 3 [--modes parabola window] [-o OUT]
    .venv/bin/python benchmarks/bench_refinement.py --table [-o OUT]

For each seed a synthetic scene (9 views at 640x512, exact ground truth) is generated once and its depth
maps computed once per refinement mode at the acceptance setting: network input 320x256, N=5, D=128,
interval scale 1.5, DTU weights. The winner-take-all maps (``--refine none``) come from the first mode's
run (the same winners; only the offset differs), so ``none`` costs no network run. Then, for every
(refinement, thresholds) variant, only fusion and evaluation run again:

- depth maps against the ground truth (at the network resolution): median absolute error, and the
  share of valid pixels within 0.25 and 0.5 of the hypothesis spacing;
- where the authors' level rule (levels 2..10) loses pixels: each pixel with ground truth classed by
  the photometric and the geometric test, how many sources agree, whether one that agrees at level 1
  is opposed, and how many of each class are right (:func:`pixel_classes`);
- the fused cloud with the ``dtu`` preset's fusion (confidence 0.3) with either the paper's fixed
  thresholds (0.25 px, 1/1300) or the thresholds that follow the depth resolution, and the authors'
  levels 2..10 or the default's level 1 where no source opposes it (or always);
- precision, recall and F-score at 1% of the median ground-truth depth, voxel-thinned at tau/2 (the
  generic protocol's default) and unthinned.

The variants are :data:`VARIANTS` (those whose refinement was computed). Each seed's numbers go to
OUT/seed<N>/bench.json; ``--table`` prints the markdown tables of docs/pipeline.md from them. Finished
depth maps are kept, so a second call with more ``--modes`` runs the network only for the new ones.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from aarmvs.pipeline.fusion.options import AUTHORS_LEVELS

SIZE, NETWORK_INPUT = (640, 512), (320, 256)
NUM_VIEWS, NUM_DEPTHS, INTERVAL_SCALE = 5, 128, 1.5
PAPER_THRESHOLDS = dict(pixel_factor=0.25, depth_factor=1.0 / 1300.0)
AUTHORS = {"levels": AUTHORS_LEVELS}  # the authors' level rule: two agreeing sources or more


def depth_options(mode: str):
    from aarmvs.pipeline.depth.options import DepthOptions

    return DepthOptions.from_values(dict(weights="dtu", num_views=NUM_VIEWS, num_depths=NUM_DEPTHS,
                                         interval_scale=INTERVAL_SCALE, max_size=NETWORK_INPUT, refine=mode,
                                         device="cpu"))


def ensure_scene(root: Path, seed: int) -> Path:
    from aarmvs.synthetic.scene import generate_scene

    if not (root / "gt" / "points.ply").is_file():
        generate_scene(root, overwrite=True, views=9, size=SIZE, seed=seed)
    return root


def compute_depths(scene_root: Path, out: Path, mode: str, with_none: bool) -> None:
    """Depth maps of every view with ``mode`` into ``out/depth_<mode>`` (and winner-take-all into
    ``out/depth_none``); finished views are kept."""
    from aarmvs.io.scene import read_scene
    from aarmvs.io.layout import OutputLayout
    from aarmvs.pipeline.depth.outputs import write_pairs_for, write_view_outputs
    from aarmvs.pipeline.depth.predictor import build_predictor
    from aarmvs.pipeline.depth.prepare import ViewLoader
    from aarmvs.pipeline.depth.previous import save_settings
    from aarmvs.pipeline.depth.views import plan_views, reference_views

    scene = read_scene(scene_root)
    options = depth_options(mode)
    targets = {mode: OutputLayout(out / f"depth_{mode}")}
    if with_none:
        targets["none"] = OutputLayout(out / "depth_none")
    ids = reference_views(scene, options)
    todo = [v for v in ids if not all(t.is_finished(v) for t in targets.values())]
    for name, target in targets.items():
        save_settings(target.settings, {"depth": depth_options(name).fingerprint()})
        write_pairs_for(target, scene)
    if not todo:
        return
    predictor = build_predictor(options)
    plan = plan_views(scene, todo, options, check_inputs=False)
    with ViewLoader(scene, options.prepare, keep=2 * options.num_views + 2) as loader:
        for ref_id in todo:
            start = time.perf_counter()
            hypotheses = plan.hypotheses[ref_id]
            views = [loader.get(v) for v in plan.sets[ref_id]]
            result = predictor.infer(views, hypotheses)
            confidence = result["confidence"][0].float().cpu().numpy()
            maps = {mode: result["depth"][0].float().cpu().numpy()}
            if with_none:
                maps["none"] = np.asarray(hypotheses, dtype=np.float32)[result["index"][0].cpu().numpy()]
            for name, depth in maps.items():
                write_view_outputs(targets[name], views[0], depth, confidence, hypotheses, options.colormap)
            print(f"  {out.name} view {ref_id} ({mode}): {time.perf_counter() - start:.1f} s", flush=True)


def depth_errors(scene_root: Path, depth_dir: Path) -> dict:
    """Median absolute error and shares within 0.25 / 0.5 of the hypothesis spacing (network resolution)."""
    from aarmvs.io.cams import read_cam
    from aarmvs.io.layout import OutputLayout
    from aarmvs.io.pfm import read_pfm

    outputs = OutputLayout(depth_dir)
    errors, spacings = [], []
    for path in sorted(outputs.depth_dir.glob("*.pfm")):
        # The network input is the image at half size (mvsnet convention): its pixel centres are
        # the ground truth's even pixel centres.
        truth = np.asarray(read_pfm(scene_root / "gt" / "depth" / path.name))[::2, ::2]
        predicted = np.asarray(read_pfm(path))
        cam = read_cam(outputs.cam(int(path.stem)))
        valid = np.isfinite(truth) & (truth > 0)
        errors.append(np.abs(predicted[valid] - truth[valid]))
        spacings.append(np.full(int(valid.sum()), cam.depth_interval))
    error, spacing = np.concatenate(errors), np.concatenate(spacings)
    return {"median_abs_error": float(np.median(error)),
            "within_quarter_spacing": float(np.mean(error < 0.25 * spacing)),
            "within_half_spacing": float(np.mean(error < 0.5 * spacing)),
            "spacing": float(np.median(spacing))}


#: (name, refinement, fusion options over the dtu preset's); "paper" fixes the paper's factors, "levels
#: 2-10" is the authors' rule, "level 1 unopposed" the default's (levels 1-10, ``level_one="unopposed"``).
VARIANTS = [
    ("none, paper thresholds, levels 2-10 (the authors)", "none", {**PAPER_THRESHOLDS, **AUTHORS}),
    ("none, thresholds follow D, levels 2-10", "none", AUTHORS),
    ("parabola, paper thresholds, levels 2-10", "parabola", {**PAPER_THRESHOLDS, **AUTHORS}),
    ("parabola, thresholds follow D, levels 2-10", "parabola", AUTHORS),
    ("window, thresholds follow D, levels 2-10", "window", AUTHORS),
    ("none, paper thresholds, level 1 unopposed", "none", PAPER_THRESHOLDS),
    ("parabola, thresholds follow D, level 1 unopposed (default)", "parabola", {}),
    ("parabola, thresholds follow D, level 1 always", "parabola", {"level_one": "always"}),
    ("parabola, thresholds follow D, level 1 unopposed, no confidence test", "parabola",
     {"confidence_threshold": 0.0}),
]


def pixel_classes(scene_root: Path, depth_dir: Path, refine: str) -> dict:
    """Where the authors' rule (levels 2-10, thresholds that follow D) loses pixels, against the ground truth.

    Every pixel with a ground-truth depth is classed by the photometric test (confidence 0.3) and the
    geometric test; geometric failures by how many sources agree at the loosest level and, for one
    source within the tightest factors, whether another source opposes it (what level 1 unopposed
    adds). Per class: the share of pixels and the share within 1% of the median depth of the truth.
    """
    from aarmvs.io.pfm import read_pfm
    from aarmvs.io.scene import read_scene
    from aarmvs.io.layout import OutputLayout
    from aarmvs.pipeline.fusion.filtering import (
        depth_samples, opposed_mask, reproject, required_levels, resolution_thresholds, stack_sources,
    )
    from aarmvs.pipeline.fusion.fuse import source_ids
    from aarmvs.pipeline.fusion.options import FusionOptions
    from aarmvs.pipeline.run.reconstruct import load_depth_outputs

    scene = read_scene(scene_root)
    ids = sorted(scene.views)
    depths, confidences, cameras, _, resolutions = load_depth_outputs(OutputLayout(depth_dir), ids,
                                                                      torch.device("cpu"), refine)
    options = FusionOptions(**AUTHORS)
    pairs = {ref: [src for src, _ in sources] for ref, sources in scene.pairs.items()}
    truths = {v: torch.from_numpy(np.ascontiguousarray(read_pfm(scene_root / "gt" / "depth" / f"{v:08d}.pfm"),
                                                       dtype=np.float32)[::2, ::2]) for v in ids}
    tau = 0.01 * float(torch.cat([t[torch.isfinite(t) & (t > 0)] for t in truths.values()]).median())
    classes: dict[str, list[torch.Tensor]] = {}
    for view in ids:
        depth, truth = depths[view], truths[view]
        sources = source_ids(view, pairs, depths, options.max_sources)
        stack = stack_sources([depth_samples(depths[s]) for s in sources], [cameras[s] for s in sources])
        thresholds = resolution_thresholds(options, resolutions[view], depth)
        trip = reproject(depth, cameras[view], stack)
        required = torch.where(trip.valid, required_levels(trip.pixel_error, trip.relative_depth_error, thresholds),
                               torch.inf)
        agree = torch.stack([(required < level).sum(0) for level in range(1, 11)])  # row i: level i + 1
        geometric = torch.stack([agree[level - 1] >= level for level in options.levels]).any(0)
        photometric = confidences[view] >= options.confidence_threshold
        one_tight = ~geometric & (agree[0] == 1)
        opposed = opposed_mask(trip.source_gap, thresholds, options)
        masks = {
            "kept by the authors' rule": photometric & geometric,
            "confidence fails, geometry passes": ~photometric & geometric,
            "both fail": ~photometric & ~geometric,
            "geometry fails: no source agrees": photometric & (agree[-1] == 0),
            "geometry fails: one source agrees": photometric & ~geometric & (agree[-1] == 1),
            "geometry fails: two or more agree, too loosely": photometric & ~geometric & (agree[-1] >= 2),
            "geometry fails, one source within level 1, unopposed": photometric & one_tight & ~opposed,
            "geometry fails, one source within level 1, opposed": photometric & one_tight & opposed,
        }
        valid = torch.isfinite(truth) & (truth > 0) & (depth > 0)
        right = (depth - truth).abs() < tau
        for name, mask in masks.items():
            classes.setdefault(name, []).append(right[mask & valid])
        classes.setdefault("all", []).append(right[valid])
    total = sum(int(r.numel()) for r in classes.pop("all"))
    return {name: {"share": sum(int(r.numel()) for r in parts) / total,
                   "right": float(torch.cat(parts).float().mean()) if sum(int(r.numel()) for r in parts) else 0.0}
            for name, parts in classes.items()}


def fuse_and_score(scene_root: Path, depth_dir: Path, refine: str, fusion_changes: dict, report: Path) -> dict:
    """Fusion with the dtu preset's options changed by ``fusion_changes``, then the F-scores."""
    from aarmvs.evaluation.options import PointCloudOptions
    from aarmvs.evaluation.evaluate import evaluate_point_cloud
    from aarmvs.io.scene import read_scene
    from aarmvs.io.layout import OutputLayout
    from aarmvs.pipeline.run.presets import preset_fusion_options, with_overrides
    from aarmvs.pipeline.run.options import ReconstructOptions
    from aarmvs.pipeline.run.reconstruct import fuse_outputs, fusion_thresholds, median_depth

    scene = read_scene(scene_root)
    outputs = OutputLayout(depth_dir)
    ids = sorted(scene.views)
    fusion = with_overrides(preset_fusion_options("dtu"), fusion_changes)
    options = ReconstructOptions(preset="dtu", depth=depth_options(refine), fusion=fusion, show_progress=False)
    result = fuse_outputs(outputs, scene, ids, options)
    tau = 0.01 * median_depth(scene_root / "gt" / "depth", ids, {})
    scores = {"points": int(len(result.points)), "tau": tau, "factors": fusion_thresholds(result.stats)}
    for protocol, weighting in (("thinned", "voxel"), ("unthinned", "none")):
        cloud = PointCloudOptions(threshold=tau, area_weighting=weighting)
        metrics = evaluate_point_cloud(outputs.fused_cloud, scene_root / "gt" / "points.ply", cloud,
                                       report / protocol)["point_cloud"]["metrics"]
        scores[protocol] = {k: metrics[k] for k in ("precision", "recall", "fscore")}
    return scores


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3], help="scene seeds")
    parser.add_argument("--modes", nargs="+", default=["parabola"], help="refinements with a network run")
    parser.add_argument("--table", action="store_true", help="only print the tables of the finished seeds")
    parser.add_argument("-o", "--output", type=Path, default=Path("bench_output/refinement"), help="output folder")
    args = parser.parse_args()
    if args.table:
        print(markdown_tables(args.output))
        return
    for seed in args.seeds:
        out = args.output / f"seed{seed}"
        scene_root = ensure_scene(out / "scene", seed)
        for position, mode in enumerate(args.modes):
            compute_depths(scene_root, out, mode, with_none=position == 0)
        rows: dict = {"depth": {}, "fusion": {}}
        for refine in ["none", *args.modes]:
            rows["depth"][refine] = depth_errors(scene_root, out / f"depth_{refine}")
        rows["pixels"] = pixel_classes(scene_root, out / f"depth_{args.modes[0]}", args.modes[0])
        for name, refine, changes in VARIANTS:
            if refine in rows["depth"]:
                rows["fusion"][name] = fuse_and_score(scene_root, out / f"depth_{refine}", refine, changes,
                                                      out / "reports" / name.replace(" ", "_").replace(",", ""))
                print(f"seed {seed}, {name}: {rows['fusion'][name]['thinned']}", flush=True)
        (out / "bench.json").write_text(json.dumps(rows, indent=2) + "\n")
    print(markdown_tables(args.output))


def markdown_tables(output: Path) -> str:
    """The depth-error table and the F-score table over every finished seed."""
    seeds = {int(p.parent.name[4:]): json.loads(p.read_text()) for p in sorted(output.glob("seed*/bench.json"))}
    lines = ["| seed | refine | median abs error (mm) | within 0.25 spacing | within 0.5 spacing |",
             "| --- | --- | --- | --- | --- |"]
    for seed, rows in sorted(seeds.items()):
        for refine, errors in rows["depth"].items():
            lines.append(f"| {seed} | {refine} | {errors['median_abs_error']:.2f} | "
                         f"{100 * errors['within_quarter_spacing']:.1f}% | {100 * errors['within_half_spacing']:.1f}% |")
    names = next(iter(seeds.values())).get("pixels", {}) if seeds else {}
    lines += ["", "| pixels (first refinement, levels 2-10) | " + " | ".join(f"seed {s}" for s in sorted(seeds)) + " |",
              "| --- |" + " --- |" * len(seeds)]
    for name in names:
        cells = [seeds[s]["pixels"][name] for s in sorted(seeds) if "pixels" in seeds[s]]
        lines.append(f"| {name} | " + " | ".join(f"{100 * c['share']:.1f}% ({100 * c['right']:.0f}% right)"
                                              for c in cells) + " |")
    lines += ["", "| seed | variant | factors per level | P | R | F | F unthinned |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for seed, rows in sorted(seeds.items()):
        for name, scores in rows["fusion"].items():
            pixel, depth = scores["factors"]["pixel"], scores["factors"]["depth"]
            factors = (f"{pixel[0]:.2f}-{pixel[1]:.2f} px, 1/{1 / depth[0]:.0f}-1/{1 / depth[1]:.0f}"
                       if pixel[0] != pixel[1] else f"{pixel[0]:.2f} px, 1/{1 / depth[0]:.0f}")
            thinned = scores["thinned"]
            lines.append(f"| {seed} | {name} | {factors} | {100 * thinned['precision']:.1f} | "
                         f"{100 * thinned['recall']:.1f} | {100 * thinned['fscore']:.1f} | "
                         f"{100 * scores['unthinned']['fscore']:.1f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    main()
