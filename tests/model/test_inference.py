"""The one inference settings object: checked when made, passed explicitly, never read from the network
or from an ambient autocast; the engines never import the network."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import pytest
import torch

import aarmvs.model.engines
from aarmvs.errors import AarmvsError
from aarmvs.model.inference import InferenceSettings
from aarmvs.model.network import AARMVSNet
from tests.model.engines.test_engines import engine_inputs

pytestmark = pytest.mark.usefixtures("single_thread")


@pytest.mark.parametrize("bad, message", [
    (dict(engine="fast"), "inference engine"), (dict(kernels="simd"), "kernels"), (dict(refine="cubic"), "refine"),
    (dict(dtype=torch.float16), "dtype"),
])
def test_settings_are_checked_when_made(bad, message) -> None:
    with pytest.raises(AarmvsError, match=message):
        InferenceSettings(**bad)


def test_settings_are_frozen_and_the_network_holds_none() -> None:
    settings = InferenceSettings()
    with pytest.raises(dataclasses.FrozenInstanceError):
        settings.refine = "parabola"
    model = AARMVSNet()
    assert not any(hasattr(model, name) for name in ("kernels", "refine", "step_compiler"))


def test_an_ambient_autocast_changes_nothing() -> None:
    torch.manual_seed(3)
    model = AARMVSNet().eval()
    features, projections, depth_values = engine_inputs(views=3, depths=6, seed=4)
    plain = model.infer_from_features(features, projections, depth_values)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        under_autocast = model.infer_from_features(features, projections, depth_values)
    low = model.infer_from_features(features, projections, depth_values, InferenceSettings(dtype=torch.bfloat16))
    assert torch.equal(under_autocast["index"], plain["index"])
    assert torch.equal(under_autocast["confidence"], plain["confidence"])
    assert not torch.equal(low["confidence"], plain["confidence"])  # the settings' dtype is what counts


def test_refinement_comes_from_the_settings() -> None:
    torch.manual_seed(3)
    model = AARMVSNet().eval()
    features, projections, depth_values = engine_inputs(views=3, depths=6, seed=5)
    winner = model.infer_from_features(features, projections, depth_values)
    refined = model.infer_from_features(features, projections, depth_values, InferenceSettings(refine="parabola"))
    assert torch.equal(refined["index"], winner["index"])
    hypotheses = depth_values[0][winner["index"]]
    assert torch.equal(winner["depth"], hypotheses) and not torch.equal(refined["depth"], hypotheses)


def test_the_engines_do_not_import_the_network() -> None:
    folder = Path(aarmvs.model.engines.__file__).parent
    for path in folder.glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom):
                assert node.module not in ("aarmvs.model.network", "aarmvs.model.inference"), path.name
