"""Which filter removes the pixels: the shares of valid depth that pass the confidence test, the
geometric check and both, for finished runs, under the default fusion and three variants.

    .venv/bin/python benchmarks/bench_filter_shares.py SCENE RUN [RUN ...] [--preset fast]

Each RUN is an ``aarmvs reconstruct`` output folder of SCENE (e.g. ``bench_scan24.py`` runs at several D).
Its depth maps are filtered and fused again, in memory, as the preset's fusion does (the default), without
the confidence test (``--confidence 0``), with the thresholds from the measured error (``--thresholds
measured``), and with both; one line per run and variant: points, and the shares of the valid depth
pixels that pass the confidence test (photometric), the geometric check and both (kept).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

VARIANTS = {
    "default": {},
    "no confidence test": {"confidence_threshold": 0.0},
    "measured thresholds": {"thresholds": "measured"},
    "both": {"confidence_threshold": 0.0, "thresholds": "measured"},
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scene", type=Path, help="the scene folder the runs reconstructed")
    parser.add_argument("runs", type=Path, nargs="+", help="reconstruct output folders")
    parser.add_argument("--preset", default="fast", help="whose fusion options are the default")
    args = parser.parse_args()

    import torch

    from aarmvs.io.layout import OutputLayout
    from aarmvs.io.scene import read_scene
    from aarmvs.pipeline.fusion.fuse import fuse_scene
    from aarmvs.pipeline.run.presets import preset_fusion_options, with_overrides
    from aarmvs.pipeline.run.reconstruct import load_depth_outputs
    from common import machine_line

    print(machine_line(torch.get_num_threads()))
    scene = read_scene(args.scene)
    pairs = {ref: [src for src, _ in sources] for ref, sources in scene.pairs.items()}
    for run in args.runs:
        outputs = OutputLayout(run)
        ids = sorted(int(p.stem) for p in outputs.depth_dir.glob("*.pfm"))
        refine = json.loads(outputs.settings.read_text())["depth"]["refine"]  # the depth resolution's residual
        for name, changes in VARIANTS.items():
            maps = load_depth_outputs(outputs, ids, torch.device("cpu"), refine)
            options = with_overrides(preset_fusion_options(args.preset), changes).validate()
            depths, confidences, cameras, images, resolutions = maps
            result = fuse_scene(depths, confidences, cameras, images, pairs, options, resolutions=resolutions)
            stats = [result.stats[v] for v in ids]
            valid = max(1, sum(s.valid_depth for s in stats))
            shares = {label: sum(getattr(s, field) for s in stats) / valid
                      for label, field in (("photometric", "photometric"), ("geometric", "geometric"), ("kept", "final"))}
            print(f"{run.name}: {name}: {len(result.points)} points, " +
                  ", ".join(f"{label} {100 * share:.1f}%" for label, share in shares.items()), flush=True)


if __name__ == "__main__":
    main()
