"""Settings files: a JSON object or a TOML table read into a dict, with one clear error per problem."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path
from typing import Any

from aarmvs.errors import file_error


def read_table_file(path: str | Path) -> dict[str, Any]:
    """The table in a ``.toml`` file, or the object in a JSON file (any other suffix)."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as error:
        raise file_error(path, f"cannot read config ({error.strerror})") from None
    try:
        data = tomllib.loads(text) if path.suffix.lower() == ".toml" else json.loads(text)
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as error:
        raise file_error(path, f"not valid {path.suffix.lstrip('.') or 'JSON'}: {error}") from None
    if not isinstance(data, dict):
        raise file_error(path, "the config must be a table/object of options")
    return data
