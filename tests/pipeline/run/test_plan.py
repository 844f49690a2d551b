"""The plan line before the depth stage and the warnings after a poor fusion."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import pytest
import torch

from aarmvs.pipeline.depth.predict import DepthOptions
from aarmvs.pipeline.run.plan import (
    PROBE_MIN_SECONDS,
    ProbeRate,
    RunPlan,
    format_seconds,
    fusion_warnings,
    make_plan,
    nominal_rate,
    planned_workers,
    probe_rate,
    share_at_sweep_ends,
    stage_rate,
)
from tests.support import SHARED

WEIGHTS = SHARED / "weights" / "model_dtu_v2.ckpt"


def test_share_at_sweep_ends_counts_pixels_within_half_a_step() -> None:
    near, far, count = 1.0, 2.0, 11  # step 0.1
    depth = np.array([[1.0, 1.04, 1.5, 1.96], [2.0, 1.2, np.nan, 0.0]])
    assert share_at_sweep_ends(depth, near, far, count) == pytest.approx(4 / 6)
    assert share_at_sweep_ends(np.full((2, 2), np.nan), near, far, count) == 1.0


def test_warning_for_a_view_outside_the_sweep_and_a_poor_cloud() -> None:
    inside = np.full((10, 10), 1.5)
    outside = np.full((10, 10), 1.0)
    sweeps = {0: (1.0, 2.0, 64), 1: (1.0, 2.0, 64)}
    lines = fusion_warnings(0, {0: inside, 1: outside}, sweeps, user_range=True)
    assert len(lines) == 2
    assert lines[0].startswith("warning: view 1: 100%") and "--interval-scale" in lines[0]
    assert "keeps 0 points" in lines[1] and "1 of 2 views" in lines[1]
    assert fusion_warnings(50, {0: inside}, {0: sweeps[0]}, user_range=False) == []  # 50% of the pixels
    poor = fusion_warnings(0, {0: inside}, {0: sweeps[0]}, user_range=False)
    assert len(poor) == 1 and "--confidence" in poor[0]
    far = fusion_warnings(0, {1: outside}, {1: sweeps[1]}, user_range=False)
    assert "--depth-min and --depth-max" in far[0]


def test_estimate_and_plan_line() -> None:
    rate = ProbeRate(per_image=2.0, per_view=1.0, per_hypothesis=0.5)
    assert rate.estimate(images=10, views=10, num_depths=64) == pytest.approx(20 + 10 * 33)
    plan = RunPlan(10, 10, (1600, 1200), (400, 296), 5, 64, "linear 425-936", "fp32", "cpu", 1, 350.0)
    assert plan.describe() == ("plan: 10 views, input 400x296 (from 1600x1200), N=5, D=64 (linear 425-936), "
                               "fp32, cpu, 1 worker(s): about 6 min")
    done = RunPlan(10, 0, (64, 48), (64, 48), 3, 8, "linear 1-2", "fp32", "cpu", 1, None)
    assert "(10 finished)" in done.describe() and done.describe().endswith("nothing to compute")
    assert (format_seconds(45), format_seconds(600), format_seconds(9000)) == ("45 s", "10 min", "2.5 h")
    assert planned_workers(DepthOptions(workers=3), torch.device("cpu")) == 3


@pytest.mark.weights
def test_probe_estimates_a_positive_time_on_a_generated_scene(tmp_path: Path) -> None:
    from aarmvs.io.scene import read_scene
    from aarmvs.pipeline.depth.predictor import build_predictor
    from aarmvs.pipeline.depth.views import plan_views
    from aarmvs.synthetic.scene import generate_scene

    if not WEIGHTS.exists():
        pytest.skip("needs ../shared/weights/model_dtu_v2.ckpt")
    scene = read_scene(generate_scene(tmp_path / "scene", views=3, size=(64, 48), seed=4))
    options = DepthOptions.from_values(dict(weights=str(WEIGHTS), num_views=3, num_depths=16, max_size=(64, 48), device="cpu"))
    predictor = build_predictor(options, torch.device("cpu"))
    views = plan_views(scene, [0, 1, 2], options)
    rate = probe_rate(predictor, scene, views.sets[0], views.hypotheses[0], options)
    assert rate.per_image > 0 and rate.per_hypothesis >= 0 and rate.per_view >= 0
    plan = make_plan(scene, views, [1, 2], options, torch.device("cpu"), rate)
    assert plan.views == 3 and plan.pending == 2 and plan.input_size == (64, 48) and plan.seconds > 0
    assert "D=16 (linear" in plan.describe() and "(1 finished)" in plan.describe()
    assert plan.describe().endswith(" s") and plan.probed

    # A stage this short is estimated from the nominal costs, without a probe; a longer one is probed.
    short = stage_rate(predictor, scene, views, [1, 2], options, torch.device("cpu"))
    assert short == nominal_rate((64, 48), 3) and not short.probed
    assert short.estimate(3, 2, 16) < PROBE_MIN_SECONDS
    assert make_plan(scene, views, [1, 2], options, torch.device("cpu"), short).describe().endswith(
        " (a short run: estimated, not probed)")
    long_options = dataclasses.replace(options, num_depths=1024)  # nominally 19 s: the probe's 8 hypotheses pay
    long_views = plan_views(scene, [0, 1, 2], long_options)
    probed = stage_rate(predictor, scene, long_views, [1, 2], long_options, torch.device("cpu"))
    assert probed.probed and nominal_rate((64, 48), 3).estimate(3, 2, 1024) >= PROBE_MIN_SECONDS


@pytest.mark.weights
def test_prepare_kernels_says_when_it_compiles_and_then_finds_them_cached(tmp_path: Path, monkeypatch, capsys) -> None:
    from aarmvs.pipeline.depth.predictor import build_predictor
    from aarmvs.model.engines.kernel_compile import expected_seconds, usable_cores
    from aarmvs.pipeline.run.plan import prepare_kernels
    from aarmvs.progress import format_seconds

    if not WEIGHTS.exists():
        pytest.skip("needs ../shared/weights/model_dtu_v2.ckpt")
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("AARMVS_CACHE", str(tmp_path))  # no marker there yet: a first run on this machine
    predictor = build_predictor(DepthOptions(weights=str(WEIGHTS), device="cpu"), torch.device("cpu"))
    prepare_kernels(predictor, torch.device("cpu"), show=True)
    first = capsys.readouterr().err.splitlines()
    said = re.fullmatch(r"compiling the CPU kernels for fp32 in (\d+) process(es)? \(once per numba version and CPU: "
                        r"about (\d+) s, cached in (.+)\)", first[0])
    assert said and said[4] == str(tmp_path / "numba")
    processes = int(said[1])
    assert 1 <= processes <= usable_cores() and (said[2] == "es") == (processes > 1)
    assert said[3] == format_seconds(expected_seconds("fp32", processes)).removesuffix(" s")
    assert first[1].startswith("CPU kernels compiled in ")
    prepare_kernels(predictor, torch.device("cpu"), show=True)
    assert capsys.readouterr().err == ""
    eager = build_predictor(DepthOptions(weights=str(WEIGHTS), device="cpu", kernels="eager"), torch.device("cpu"))
    monkeypatch.setenv("AARMVS_CACHE", str(tmp_path / "other"))
    prepare_kernels(eager, torch.device("cpu"), show=True)  # eager operations compile nothing
    assert capsys.readouterr().err == ""
