"""``aarmvs reconstruct --config FILE``: the settings of an earlier run (its ``settings.json``) or a TOML file.

Both hold a ``preset`` and tables ``depth`` and ``fusion`` whose keys are
:class:`~aarmvs.pipeline.depth.options.DepthOptions` and
:class:`~aarmvs.pipeline.fusion.fuse.FusionOptions` fields, e.g.::

    preset = "fast"
    [depth]
    num_depths = 96
    [fusion]
    confidence_threshold = 0.2

A ``settings.json`` written by a run holds every effective value, so ``--config OUT/settings.json``
repeats that run; flags given with ``--config`` override its values. A fusion option added after the
file was written takes the value that does what the run did then (:data:`ADDED_FUSION_FIELDS`).
"""

from __future__ import annotations

from pathlib import Path

from aarmvs.errors import file_error
from aarmvs.io.decode import decode_fields
from aarmvs.io.tables import read_table_file
from aarmvs.pipeline.depth.options import DepthOptions
from aarmvs.pipeline.fusion.fuse import FusionOptions


#: Fusion options that a run's settings.json may lack (written before they existed), with the value that
#: repeats that run: level 0 had no texture test.
ADDED_FUSION_FIELDS = {"level_zero_contrast": 0.0}


def read_config(path: str | Path) -> dict:
    """``{"preset": str | None, "depth": {...}, "fusion": {...}}`` from a settings.json or TOML file."""
    path = Path(path)
    values = read_table_file(path)
    if "depth_run" in values and isinstance(values.get("fusion"), dict):  # written by a run
        values["fusion"] = {**ADDED_FUSION_FIELDS, **values["fusion"]}
    preset = values.get("preset")
    if preset is not None and not isinstance(preset, str):
        raise file_error(path, f"preset must be a name, got {preset!r}")
    return {"preset": preset.split(":")[-1] if preset else None,
            "depth": _table(path, values, "depth", DepthOptions), "fusion": _table(path, values, "fusion", FusionOptions)}


def _table(path: Path, values: dict, name: str, options_type) -> dict:
    """The ``name`` table's settings, each of its field's type (lists become tuples where the field is one);
    ``depth`` holds :meth:`DepthOptions.value_names`."""
    table = values.get(name, {})
    if not isinstance(table, dict):
        raise file_error(path, f"{name} must be a table of settings")
    return decode_fields(table, options_type, path, name)
