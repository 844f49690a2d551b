"""``aarmvs demo``: the synthetic acceptance test (precision/recall) and a small DTU scan 24 coverage test."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from aarmvs.cli import main
from tests.demo_run import GROUP, demo_run_once
from tests.support import SHARED

DATA = SHARED / "data"
#: The demo's run (about 150 CPU seconds) is the cost of these tests: made once, on one worker.
pytestmark = pytest.mark.xdist_group(GROUP)


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory) -> Path:
    run = demo_run_once(tmp_path_factory)
    assert run.exit_code == 0
    return run.output


@pytest.mark.slow
@pytest.mark.weights
def test_synthetic_scene_precision_and_recall(demo_run: Path) -> None:
    """7 views at 640x512 with the DTU weights: precision >= 95%, recall >= 70% at 1% of the median depth,
    both clouds voxel-thinned at half that distance (measured: 98.5%, 74.5%; docs/pipeline.md)."""
    evaluation = json.loads((demo_run / "synthetic" / "evaluation" / "report.json").read_text())
    cloud = evaluation["point_cloud"]["metrics"]
    assert cloud["area_weighting"] == "voxel" and cloud["voxel_size"] == pytest.approx(cloud["threshold"] / 2)
    assert cloud["precision"] >= 0.95 and cloud["recall"] >= 0.70, cloud
    assert (demo_run / "synthetic_scene" / "images").is_dir()
    assert len(list((demo_run / "synthetic" / "depth_png").glob("*.png"))) == 7


@pytest.mark.slow
@pytest.mark.weights
def test_dtu_scan24_mask_coverage(demo_run: Path) -> None:
    """Eight views at 160x120: the fused points cover >= 75% of the object masks on average.

    (The full criterion, >= 80% over all 49 views at ~400x300, is benchmarks/bench_scan24.py.)
    """
    if not (DATA / "dtu_scan24_mvsnet").is_dir() or not (DATA / "dtu_scan24" / "mask").is_dir():
        pytest.skip("needs ../shared/data/dtu_scan24_mvsnet and dtu_scan24/mask")
    import numpy as np

    from aarmvs.pipeline.run.demo import DTU_VIEWS, demo_options, dtu_mask_coverage

    summary = json.loads((demo_run / "dtu_scan24" / "summary.json").read_text())
    assert summary["views"] == len(DTU_VIEWS) and summary["points"] > 10000
    options = demo_options("dtu", (160, 120), "cpu", True, DTU_VIEWS)
    coverage = dtu_mask_coverage(demo_run / "dtu_scan24", DATA / "dtu_scan24" / "mask", DTU_VIEWS, options.depth)
    assert np.mean(list(coverage.values())) >= 0.75, coverage


@pytest.mark.slow
@pytest.mark.weights
def test_rerun_resumes_every_view(demo_run: Path, capsys) -> None:
    report = demo_run / "synthetic" / "evaluation" / "report.json"
    created = json.loads(report.read_text())["created"]
    assert main(["demo", "-o", str(demo_run), "--quiet", "--no-dtu"]) == 0
    printed = capsys.readouterr().out
    assert "7 resumed" in printed and "points:" in printed and "precision" in printed
    # The same cloud against the same truth: the report is kept, not made again.
    assert json.loads(report.read_text())["created"] == created
    assert str(demo_run / "synthetic" / "fused.ply") in printed
