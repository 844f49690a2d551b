"""Typed decoding of every JSON or TOML file the tool reads: settings (``--config``), ``summary.json``,
training ``state.json``/``config.json``, safetensors metadata and the weights' sidecar.

A file is read in two steps, and each bad file ends in one line ``FILE: problem``:

1. :func:`read_document` reads at most :data:`MAX_DOCUMENT_BYTES` (the size is checked before the read),
   decodes UTF-8, parses JSON or TOML and refuses values nested deeper than :data:`MAX_NESTING` or
   integers beyond :data:`MAX_INTEGER` (a 400-digit number is no setting).
2. :func:`decode` turns the parsed value into a typed record (an options dataclass, a ``TypedDict``,
   ``list[int]``, ...) with pydantic in strict mode: no string becomes a number, no number a string,
   floats are finite; lists stand for tuples, as JSON has none. The first bad field is named by its path:
   ``FILE: field depth.num_depths: expected an integer, got "many"``.

pydantic is used because its ``TypeAdapter`` validates the project's plain dataclasses and
``TypedDict``s as they are (no second schema to keep in step) and reports the path of every bad field;
msgspec needs its own ``Struct`` types for the same, cattrs reports paths only as nested exception groups.
The options' own ``validate()`` still checks ranges after the types are right.
"""

from __future__ import annotations

import dataclasses
import json
import math
import tomllib
import typing
from functools import cache
from pathlib import Path
from typing import Any, TypeVar

from aarmvs.errors import AarmvsError, file_error

T = TypeVar("T")

#: Settings, summaries, training states and sidecars are far smaller; a larger file is not one of them.
MAX_DOCUMENT_BYTES = 64 * 1024 * 1024
#: Deepest nesting of lists and objects accepted (the tool's own files use at most 6).
MAX_NESTING = 32
#: Largest integer magnitude accepted in a document (2^63 - 1, what every size and count fits in).
MAX_INTEGER = 2**63 - 1

_EXPECTED = {
    "int_type": "an integer", "int_parsing": "an integer", "int_from_float": "an integer",
    "float_type": "a number", "float_parsing": "a number", "finite_number": "a finite number",
    "string_type": "text", "bool_type": "true or false", "bool_parsing": "true or false",
    "list_type": "a list", "tuple_type": "a list", "dict_type": "an object", "model_type": "an object",
    "dataclass_type": "an object", "typed_dict_type": "an object", "none_required": "null",
    "missing": "a value (the field is missing)", "extra_forbidden": "no such field",
}  # fmt: skip


def read_document(path: str | Path, what: str = "JSON", max_bytes: int = MAX_DOCUMENT_BYTES,
                  finite: bool = True) -> Any:
    """The parsed content of a JSON file (a TOML file where the name ends in ``.toml``), bounded in size
    and nesting; raises :class:`AarmvsError` naming ``path`` otherwise. ``what`` names the file's role;
    ``finite=False`` accepts NaN and infinities (reports of empty clouds hold them)."""
    path = Path(path)
    try:
        with open(path, "rb") as handle:
            data = handle.read(max_bytes + 1)
    except OSError as error:
        raise file_error(path, f"cannot read {what} ({error.strerror or error})") from None
    if len(data) > max_bytes:
        raise file_error(path, f"{what} is larger than {max_bytes // 2**20} MiB; not one of the tool's files")
    return parse_document(data, path, what, toml=path.suffix.lower() == ".toml", finite=finite)


def parse_document(data: bytes | str, path: str | Path, what: str = "JSON", toml: bool = False,
                   finite: bool = True) -> Any:
    """:func:`read_document` for content already read (``data``), e.g. a safetensors metadata entry."""
    try:
        text = data.decode("utf-8") if isinstance(data, bytes) else data
    except UnicodeDecodeError as error:
        raise file_error(path, f"{what} is not UTF-8 text (byte {error.start})") from None
    kind = "TOML" if toml else "JSON"
    try:
        constant = _reject_constant if finite else None
        value = tomllib.loads(text) if toml else json.loads(text, parse_constant=constant)
    except RecursionError:
        raise file_error(path, f"{what} is nested deeper than {MAX_NESTING} levels") from None
    except (tomllib.TOMLDecodeError, ValueError) as error:
        raise file_error(path, f"{what} is not valid {kind}: {error}") from None
    check_shape(value, path, what, finite)
    return value


def _reject_constant(name: str) -> float:
    raise ValueError(f"{name} is not a JSON number")


def check_shape(value: Any, path: str | Path, what: str = "JSON", finite: bool = True) -> None:
    """Refuses nesting deeper than :data:`MAX_NESTING`, integers beyond :data:`MAX_INTEGER` and (with
    ``finite``) non-finite floats anywhere in ``value`` (walked without recursion)."""
    stack: list[tuple[Any, int, str]] = [(value, 0, "")]
    while stack:
        item, depth, where = stack.pop()
        if isinstance(item, (dict, list)):
            if depth >= MAX_NESTING:
                raise file_error(path, f"{what} is nested deeper than {MAX_NESTING} levels (at {where or 'the top'})")
            children = item.items() if isinstance(item, dict) else enumerate(item)
            stack.extend((child, depth + 1, _join(where, key)) for key, child in children)
        elif isinstance(item, int) and not isinstance(item, bool) and abs(item) > MAX_INTEGER:
            raise file_error(path, f"field {where}: {_shown(item)} is out of range (at most {MAX_INTEGER})")
        elif finite and isinstance(item, float) and not math.isfinite(item):
            raise file_error(path, f"field {where}: expected a finite number, got {item}")


def decode(value: Any, target: type[T] | Any, path: str | Path, prefix: str = "") -> T:
    """``value`` (parsed JSON) as ``target``, checked in strict mode; raises :class:`AarmvsError`
    ``PATH: field PREFIX.a.b: expected ..., got ...`` for the first bad field."""
    from pydantic import ValidationError

    try:
        text = json.dumps(value)
    except (TypeError, ValueError) as error:  # a TOML date, say
        raise file_error(path, f"holds a value JSON has no type for ({error})") from None
    try:
        return _adapter(target).validate_json(text, strict=True)
    except ValidationError as error:
        raise file_error(path, describe(error.errors(include_url=False), value, prefix)) from None


def decode_fields(value: Any, options_type: type, path: str | Path, prefix: str = "") -> dict[str, Any]:
    """Some fields of the dataclass ``options_type`` (an object whose keys are field names, each optional)
    as typed values; unknown keys and wrong types raise :class:`AarmvsError` naming the field."""
    return dict(decode(value, partial_fields(options_type), path, prefix))


@cache
def partial_fields(options_type: type) -> type:
    """A ``TypedDict`` of every field of ``options_type``, none of them required; an options type whose
    values are flat (a nested dataclass's fields among its own) names them and their types by a
    ``value_types()`` class method."""
    from pydantic import ConfigDict
    from typing_extensions import TypedDict

    if hasattr(options_type, "value_types"):
        fields = dict(options_type.value_types())
    else:
        hints = typing.get_type_hints(options_type)
        fields = {field.name: hints[field.name] for field in dataclasses.fields(options_type)}
    record = TypedDict(f"Partial{options_type.__name__}", fields, total=False)  # type: ignore[misc]
    record.__pydantic_config__ = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)  # type: ignore[attr-defined]
    return record


@cache
def _adapter(target: Any):
    from pydantic import TypeAdapter

    return TypeAdapter(target)


def describe(errors: list[dict[str, Any]], value: Any, prefix: str = "") -> str:
    """``field a.b: expected X (or Y), got V`` for the first bad field of pydantic's ``errors``."""
    first = _field_path(errors[0]["loc"], value)
    same = [error for error in errors if _field_path(error["loc"], value) == first]
    expected = list(dict.fromkeys(_expectation(error) for error in same))
    name = ".".join(str(part) for part in (prefix, *first) if part != "")
    target = _lookup(value, first)
    if same[0]["type"] == "extra_forbidden":
        return f"field {name}: unknown field"
    if same[0]["type"] == "missing":
        short = isinstance(errors[0]["loc"][-1], int)
        return f"field {name}: too few items, got {_shown(target)}" if short else f"field {name}: missing"
    return f"field {name or '(top)'}: expected {' or '.join(expected)}, got {_shown(target)}"


def _field_path(loc: tuple, value: Any) -> tuple:
    """The parts of pydantic's ``loc`` that are keys or indices of ``value`` (not union branch names)."""
    found, current = [], value
    for part in loc:
        if isinstance(current, dict) and part in current:
            current = current[part]
        elif isinstance(current, list) and isinstance(part, int) and 0 <= part < len(current):
            current = current[part]
        elif isinstance(current, dict) and isinstance(part, str) and part not in current:
            found.append(part)  # a missing or unknown key
            break
        else:
            continue
        found.append(part)
    return tuple(found)


def _lookup(value: Any, path: tuple) -> Any:
    for part in path:
        try:
            value = value[part]
        except (KeyError, IndexError, TypeError):
            return None
    return value


def _expectation(error: dict[str, Any]) -> str:
    if error["type"] == "literal_error":
        return "one of " + error["ctx"]["expected"].replace("'", '"') if "ctx" in error else "a listed value"
    if error["type"] in ("too_short", "too_long") and "ctx" in error:
        return f"a list of {error['ctx'].get('min_length', error['ctx'].get('max_length'))} items"
    return _EXPECTED.get(error["type"], error["msg"][0].lower() + error["msg"][1:])


def _shown(value: Any, width: int = 40) -> str:
    text = json.dumps(value)
    return text if len(text) <= width else text[: width - 3] + "..."


def _join(where: str, key: Any) -> str:
    return f"{where}.{key}" if where else str(key)


def not_an_object(path: str | Path, what: str, value: Any) -> AarmvsError:
    """The error for a document whose top level is not an object."""
    return file_error(path, f"{what} must be a JSON object, got {_shown(value)}")
