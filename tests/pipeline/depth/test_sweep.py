"""Depth sweeps: a preset fixes the range, D only the spacing; explicit ranges and their coverage warning."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from aarmvs.errors import AarmvsError
from aarmvs.pipeline.depth.sweep import (
    SweepSettings,
    coverage_warning,
    covered_share,
    scene_depth_range,
    sweep_hypotheses,
    sweep_range,
    uses_inverse_depth,
)
from tests.support import SHARED

DTU = SHARED / "data" / "dtu_scan24_mvsnet"


def _view(depth_min: float, interval: float, num_depth=None, depth_max=None, view_id: int = 3) -> SimpleNamespace:
    return SimpleNamespace(id=view_id, depth_min=depth_min, depth_interval=interval, num_depth=num_depth,
                           depth_max=depth_max)


@pytest.fixture(scope="module")
def dtu_scene():
    from aarmvs.io.scene import read_scene

    if not DTU.is_dir():
        pytest.skip("needs ../shared/data/dtu_scan24_mvsnet")
    return read_scene(DTU)


@pytest.mark.parametrize("num_depths", [64, 192, 512])
def test_dtu_cams_sweep_425_to_936_mm_whatever_d(dtu_scene, num_depths: int) -> None:
    for view_id in (0, 24, 48):
        values = sweep_hypotheses(dtu_scene.views[view_id], SweepSettings(num_depths, inverse_depth=False))
        assert len(values) == num_depths and values[0] == 425.0
        assert values[-1] == pytest.approx(425.0 + 2.5 * 0.4 * 511, abs=1e-3)  # 936 mm
        np.testing.assert_allclose(np.diff(values), 511.0 / (num_depths - 1), rtol=1e-4)


def test_d512_equals_the_authors_interval_times_0_4(dtu_scene) -> None:
    values = sweep_hypotheses(dtu_scene.views[0], SweepSettings(512, inverse_depth=False))
    np.testing.assert_allclose(values, 425.0 + 1.0 * np.arange(512), atol=1e-3)


def test_explicit_interval_scale_steps_from_depth_min_and_warns_below_95_percent(dtu_scene) -> None:
    narrow = SweepSettings(64, interval_scale=0.4, inverse_depth=False)
    values = sweep_hypotheses(dtu_scene.views[0], narrow)
    assert values[0] == 425.0 and values[1] - values[0] == pytest.approx(1.0, abs=1e-4)
    warning = coverage_warning(dtu_scene, [0, 1, 2], narrow)
    assert warning is not None and "12%" in warning and "--interval-scale" in warning  # 63 of 511 mm
    wide = SweepSettings(64, interval_scale=8.2, inverse_depth=False)  # 63 x 20.5 mm reaches past 936
    assert coverage_warning(dtu_scene, [0, 1, 2], wide) is None
    assert coverage_warning(dtu_scene, [0, 1, 2], SweepSettings(64)) is None  # the default covers it all


def test_depth_min_and_max_replace_each_end() -> None:
    view = _view(425.0, 2.5)
    assert sweep_range(view, SweepSettings(8, depth_min=500.0)) == (500.0, pytest.approx(936.0))
    assert sweep_range(view, SweepSettings(8, depth_max=700.0)) == (425.0, 700.0)
    share = covered_share(sweep_range(view, SweepSettings(8, depth_max=700.0)), scene_depth_range(view))
    assert share == pytest.approx(275.0 / 511.0)


def test_scene_ranges_from_cam_files() -> None:
    assert scene_depth_range(_view(1.0, 0.01, depth_max=4.0)) == (1.0, 4.0)
    assert scene_depth_range(_view(2.0, 0.5, num_depth=5)) == (2.0, 4.0)
    assert scene_depth_range(_view(425.0, 2.5)) == (425.0, pytest.approx(936.0))


def test_inverse_depth_rule_at_three_times_the_near_end() -> None:
    rule = SweepSettings(33)
    assert uses_inverse_depth(1.0, 3.0, rule) and not uses_inverse_depth(1.0, 2.9, rule)
    assert not uses_inverse_depth(1.0, 10.0, SweepSettings(33, inverse_depth=False))
    deep = sweep_hypotheses(_view(2.0, 0.1, depth_max=50.0), rule)
    np.testing.assert_allclose(np.diff(1.0 / deep.astype(np.float64)), (1 / 50 - 1 / 2) / 32, rtol=1e-4)
    shallow = sweep_hypotheses(_view(2.0, 0.1, depth_max=4.0), rule)
    np.testing.assert_allclose(np.diff(shallow), 2.0 / 32, rtol=1e-5)


def test_generated_scene_sweep_contains_its_ground_truth(tmp_path) -> None:
    from aarmvs.io.pfm import read_pfm
    from aarmvs.io.scene import read_scene
    from aarmvs.synthetic.scene import generate_scene

    root = generate_scene(tmp_path / "scene", views=3, size=(64, 48), seed=3)
    scene = read_scene(root)
    for view_id in scene.view_ids:
        truth = np.asarray(read_pfm(root / "gt" / "depth" / f"{view_id:08d}.pfm"))
        truth = truth[np.isfinite(truth) & (truth > 0)]
        values = sweep_hypotheses(scene.views[view_id], SweepSettings(16))
        assert values[0] <= truth.min() and truth.max() <= values[-1]


@pytest.mark.parametrize("bad", [dict(interval_scale=0.0), dict(depth_min=-1.0), dict(depth_min=5.0, depth_max=4.0),
                                 dict(interval_scale=1.0, depth_max=9.0), dict(span_intervals=float("nan"))])
def test_bad_settings(bad) -> None:
    with pytest.raises(AarmvsError):
        SweepSettings(8, **bad).validate()


@pytest.mark.parametrize("bad", [(0.0, 2.5), (-1.0, 2.5), (425.0, float("nan")), (float("inf"), 1.0)])
def test_bad_depth_ranges_name_the_view(bad) -> None:
    with pytest.raises(AarmvsError, match="view 3"):
        sweep_hypotheses(_view(*bad), SweepSettings(8))
