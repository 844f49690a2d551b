"""The view plan: each reference's view set and hypotheses, computed and checked once."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

import aarmvs.pipeline.depth.workers as workers_module
from aarmvs.errors import AarmvsError
from aarmvs.io.scene import read_scene
from aarmvs.pipeline.depth.options import DepthOptions
from aarmvs.pipeline.depth.sweep import sweep_hypotheses
from aarmvs.pipeline.depth.views import plan_views, reference_views
from aarmvs.synthetic.scene import generate_scene


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    return read_scene(generate_scene(tmp_path_factory.mktemp("views") / "scene", views=4, size=(32, 24), seed=3))


def test_the_plan_holds_each_references_set_and_hypotheses(scene) -> None:
    options = DepthOptions(num_views=3, num_depths=12)
    ids = reference_views(scene, options)
    plan = plan_views(scene, ids, options)
    assert plan.ids == tuple(ids)
    for ref_id in ids:
        assert plan.sets[ref_id] == [ref_id, *scene.sources(ref_id, 2)]
        np.testing.assert_array_equal(plan.hypotheses[ref_id], sweep_hypotheses(scene.views[ref_id], options.sweep()))
    part = plan.only(ids[1:3])
    assert part.ids == tuple(ids[1:3]) and set(part.sets) == set(part.hypotheses) == set(ids[1:3])


def test_a_view_set_that_cannot_run_is_refused_up_front(scene) -> None:
    with pytest.raises(AarmvsError, match=r"reference view\(s\) \[99\]"):
        reference_views(scene, DepthOptions(ref_views=[99]))
    with pytest.raises(AarmvsError, match="depth"):
        plan_views(scene, [0], DepthOptions(depth_min=5.0, depth_max=1.0))


def test_the_workers_do_not_import_the_stage() -> None:
    tree = ast.parse(Path(workers_module.__file__).read_text())
    imported = {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    assert "aarmvs.pipeline.depth.predict" not in imported
