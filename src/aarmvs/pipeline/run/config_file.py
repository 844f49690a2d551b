"""``aarmvs reconstruct --config FILE``: the settings of an earlier run (its ``settings.json``) or a TOML file.

Both hold a ``preset`` and tables ``depth`` and ``fusion`` whose keys are
:class:`~aarmvs.pipeline.depth.predict.DepthOptions` and
:class:`~aarmvs.pipeline.fusion.fuse.FusionOptions` fields, e.g.::

    preset = "fast"
    [depth]
    num_depths = 96
    [fusion]
    confidence_threshold = 0.2

A ``settings.json`` written by a run holds every effective value, so ``--config OUT/settings.json``
repeats that run; flags given with ``--config`` override its values.
"""

from __future__ import annotations

from dataclasses import fields
from pathlib import Path

from aarmvs.errors import file_error
from aarmvs.io.tables import read_table_file
from aarmvs.pipeline.depth.predict import DepthOptions
from aarmvs.pipeline.fusion.fuse import FusionOptions

#: Fields stored as lists in JSON or TOML that the options hold as tuples.
TUPLE_FIELDS = ("max_size", "levels")


def read_config(path: str | Path) -> dict:
    """``{"preset": str | None, "depth": {...}, "fusion": {...}}`` from a settings.json or TOML file."""
    path = Path(path)
    values = read_table_file(path)
    preset = values.get("preset")
    if preset is not None and not isinstance(preset, str):
        raise file_error(path, f"preset must be a name, got {preset!r}")
    return {"preset": preset.split(":")[-1] if preset else None,
            "depth": _table(path, values, "depth", DepthOptions), "fusion": _table(path, values, "fusion", FusionOptions)}


def _table(path: Path, values: dict, name: str, options_type) -> dict:
    table = values.get(name, {})
    if not isinstance(table, dict):
        raise file_error(path, f"{name} must be a table of settings")
    known = set(options_type.value_names()) if hasattr(options_type, "value_names") else \
        {field.name for field in fields(options_type)}
    unknown = sorted(set(table) - known)
    if unknown:
        raise file_error(path, f"unknown {name} setting(s): {', '.join(unknown)}")
    return {key: tuple(value) if key in TUPLE_FIELDS and isinstance(value, list) else value
            for key, value in table.items()}
