"""Tables: CSV written atomically, and settings files (a JSON object or a TOML table) read with one
clear error per problem."""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import Any, Mapping, Sequence

from aarmvs.errors import file_error
from aarmvs.io.atomic import atomic_write_text
from aarmvs.io.decode import read_document


def write_csv(path: str | Path, rows: Sequence[Mapping[str, Any]]) -> None:
    """Writes ``rows`` as CSV: the columns are every key in order of first appearance; None is empty."""
    columns: list[str] = []
    for row in rows:
        columns.extend(key for key in row if key not in columns)
    buffer = io.StringIO()
    writer = csv.DictWriter(buffer, fieldnames=columns, lineterminator="\n")
    writer.writeheader()
    writer.writerows({key: ("" if value is None else value) for key, value in row.items()} for row in rows)
    atomic_write_text(path, buffer.getvalue())


def read_table_file(path: str | Path) -> dict[str, Any]:
    """The table in a ``.toml`` file, or the object in a JSON file (any other suffix), bounded in size and
    nesting (:func:`aarmvs.io.decode.read_document`)."""
    data = read_document(path, "config")
    if not isinstance(data, dict):
        raise file_error(path, "the config must be a table/object of options")
    return data
