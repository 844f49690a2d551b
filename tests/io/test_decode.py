"""Typed decoding of the JSON and TOML files the tool reads: bounded size and nesting, strict field types,
the bad field named by its path, valid files decoded to exactly the values written."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from aarmvs.errors import AarmvsError
from aarmvs.io.decode import MAX_NESTING, decode_fields, read_document
from aarmvs.pipeline.depth.options import DepthOptions
from aarmvs.pipeline.fusion.options import FusionOptions


@pytest.mark.parametrize(("table", "message"), [
    ({"num_depths": "many"}, 'field depth.num_depths: expected an integer, got "many"'),
    ({"num_depths": 8.0}, "field depth.num_depths: expected an integer, got 8.0"),
    ({"num_depths": True}, "field depth.num_depths: expected an integer, got true"),
    ({"max_size": [64]}, "field depth.max_size: too few items, got [64]"),
    ({"max_size": [64, 48, 2]}, "field depth.max_size: expected a list of 2 items, got [64, 48, 2]"),
    ({"interval_scale": "x"}, 'field depth.interval_scale: expected a number, got "x"'),
    ({"workers": "many"}, 'field depth.workers: expected an integer or one of "auto", got "many"'),
    ({"fit": "stretch"}, 'field depth.fit: expected one of "crop" or "pad", got "stretch"'),
    ({"ref_views": [0, "one"]}, 'field depth.ref_views.1: expected an integer, got "one"'),
    ({"num_depth": 3}, "field depth.num_depth: unknown field"),
])  # fmt: skip
def test_a_bad_field_is_named_by_its_path(table, message) -> None:
    with pytest.raises(AarmvsError) as caught:
        decode_fields(table, DepthOptions, "run.json", "depth")
    assert str(caught.value).startswith("run.json: ") and message in str(caught.value), str(caught.value)


def test_valid_tables_decode_to_the_field_types() -> None:
    decoded = decode_fields({"max_size": [320, 240], "num_depths": 96, "interval_scale": 2, "workers": "auto",
                             "ref_views": None}, DepthOptions, "run.json")
    assert decoded == {"max_size": (320, 240), "num_depths": 96, "interval_scale": 2.0, "workers": "auto",
                       "ref_views": None}
    assert isinstance(decoded["interval_scale"], float)
    assert decode_fields({"levels": [2, 3, 4]}, FusionOptions, "run.json") == {"levels": (2, 3, 4)}
    assert DepthOptions.from_values(decoded).validate().prepare.max_size == (320, 240)


@pytest.mark.parametrize(("content", "message"), [
    (b"\xff\xfe\x00\x01", "config is not UTF-8 text (byte 0)"),
    (b'{"a": 1e999}', "field a: expected a finite number, got inf"),
    (b'{"a": NaN}', "NaN is not a JSON number"),
    (b'{"a": ' + b"9" * 400 + b"}", "field a: 9999"),
    (b"[" * 100_000 + b"]" * 100_000, f"nested deeper than {MAX_NESTING} levels"),
    (b'{"a": ' + b"[" * 40 + b"]" * 40 + b"}", f"nested deeper than {MAX_NESTING} levels (at a."),
    (b"{", "config is not valid JSON"),
])  # fmt: skip
def test_documents_are_bounded(tmp_path: Path, content: bytes, message: str) -> None:
    path = tmp_path / "config.json"
    path.write_bytes(content)
    with pytest.raises(AarmvsError) as caught:
        read_document(path, "config")
    assert str(caught.value).startswith(f"{path}: ") and message in str(caught.value), str(caught.value)


def test_size_is_checked_before_reading(tmp_path: Path) -> None:
    path = tmp_path / "big.json"
    path.write_text(json.dumps({"values": list(range(1000))}))
    with pytest.raises(AarmvsError, match="larger than 0 MiB"):
        read_document(path, "config", max_bytes=100)
    assert read_document(path, "config")["values"][-1] == 999


def test_toml_and_non_finite_reports(tmp_path: Path) -> None:
    toml = tmp_path / "run.toml"
    toml.write_text('[depth]\nnum_depths = 96\nmax_size = [320, 240]\n')
    assert read_document(toml) == {"depth": {"num_depths": 96, "max_size": [320, 240]}}
    report = tmp_path / "report.json"
    report.write_text('{"mae": NaN, "best": Infinity}')
    values = read_document(report, "report", finite=False)
    assert values["best"] == float("inf") and values["mae"] != values["mae"]
