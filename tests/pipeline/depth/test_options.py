"""DepthOptions nests PrepareOptions; flags, presets and settings files use one flat form of its values."""

from __future__ import annotations

import pytest

from aarmvs.cli import build_parser
from aarmvs.cli.depth import depth_overrides
from aarmvs.errors import AarmvsError
from aarmvs.pipeline.depth.options import DepthOptions, PrepareOptions


def test_upscale_is_reachable_from_the_command_line() -> None:
    args = build_parser().parse_args(["depth", "scene", "-o", "out", "--max-size", "64x48", "--upscale", "--fit", "pad"])
    options = DepthOptions.from_values(depth_overrides(args))
    assert options.prepare == PrepareOptions(max_size=(64, 48), fit="pad", upscale=True)
    plain = DepthOptions.from_values(depth_overrides(build_parser().parse_args(["depth", "scene", "-o", "out"])))
    assert plain == DepthOptions()


def test_the_flat_values_round_trip() -> None:
    options = DepthOptions(num_depths=48, prepare=PrepareOptions(max_size=(320, 240), resize_convention="exact"))
    assert options.values()["max_size"] == (320, 240) and "prepare" not in options.values()
    assert DepthOptions.from_values(options.values()) == options
    assert options.replaced(max_size=[160, 120], num_views=3).prepare.max_size == (160, 120)
    with pytest.raises(AarmvsError, match="unknown depth setting"):
        options.replaced(multiple=16)  # the network's, not a setting


def test_the_fingerprint_keeps_its_flat_form() -> None:
    fingerprint = DepthOptions(device="cpu", dtype="fp32").fingerprint()
    assert (fingerprint["max_size"], fingerprint["fit"], fingerprint["resize_convention"]) == ([800, 600], "crop", "mvsnet")
    assert "prepare" not in fingerprint and "upscale" not in fingerprint  # earlier runs' settings stay resumable
    upscaled = DepthOptions(device="cpu", dtype="fp32", prepare=PrepareOptions(upscale=True)).fingerprint()
    assert upscaled == {**fingerprint, "upscale": True}


def test_preparation_is_checked_with_the_rest() -> None:
    with pytest.raises(AarmvsError, match="max size"):
        DepthOptions(prepare=PrepareOptions(max_size=(4, 4))).validate()
