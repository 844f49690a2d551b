"""The view, mesh and export commands' flags are built from their options dataclasses: one flag per field,
its help the field's docstring, its value landing in the field."""

from __future__ import annotations

import dataclasses

import pytest

from aarmvs.cli import build_parser
from aarmvs.cli._options import field_help, given_options
from aarmvs.export.options import ColmapExportOptions
from aarmvs.mesh.options import MeshOptions
from aarmvs.view.options import ViewOptions

CASES = [
    (["view", "OUT"], ViewOptions, ["--host", "0.0.0.0", "--port", "9000", "--max-points", "5", "--point-size", "0.01",
                                    "--texture-size", "64", "--frustum-share", "0.1"],
     ViewOptions(host="0.0.0.0", port=9000, max_points=5, point_size=0.01, texture_size=64, frustum_share=0.1)),
    (["mesh", "OUT", "-o", "m.ply"], MeshOptions, ["--depth", "7", "--trim", "0.1", "--max-spacing", "3",
                                                   "--scale", "1.2", "--point-weight", "2"],
     MeshOptions(depth=7, trim=0.1, max_spacing=3.0, scale=1.2, point_weight=2.0)),
    (["export", "OUT", "-o", "W"], ColmapExportOptions, ["--no-filtered", "--visibility-tolerance", "0.05",
                                                         "--sparse-points", "10"],
     ColmapExportOptions(filtered=False, visibility_tolerance=0.05, sparse_points=10)),
]


@pytest.mark.parametrize(("command", "cls", "flags", "expected"), CASES)
def test_every_field_is_a_flag(command: list[str], cls: type, flags: list[str], expected) -> None:
    assert set(field_help(cls)) == {field.name for field in dataclasses.fields(cls)}  # help under every field
    parser = build_parser()
    assert cls(**given_options(parser.parse_args(command), cls)) == cls()  # the defaults, unchanged
    assert cls(**given_options(parser.parse_args(command + flags), cls)) == expected


def test_the_export_keeps_its_older_unfiltered_flag() -> None:
    args = build_parser().parse_args(["export", "OUT", "-o", "W", "--unfiltered"])
    assert given_options(args, ColmapExportOptions)["filtered"] is False
