"""Command-line flags built from options dataclasses: one flag per field, its help from the field.

A field's help is the docstring written under it in the dataclass (one place for the code, ``--help``
and the docs); its type gives the flag's parsing (``bool`` -> ``--x/--no-x``, ``Literal`` ->
choices, ``X | None`` also reads ``none``, lists and ``tuple[float, ...]`` take several values).
A command adds a new option by adding a documented field to its dataclass; a :class:`Flag` only
renames a flag or gives it a parser of its own.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import inspect
import re
import textwrap
import types
import typing
from collections.abc import Callable, Iterable, Mapping
from functools import cache
from typing import Any

NONE_WORDS = ("none", "null")
METAVARS = {str: "TEXT"}
# Each dataclass's fields under one prefix, so that nested options (``dtu.seed``) keep apart.
_DEST_SEPARATOR = "."


@dataclasses.dataclass(frozen=True)
class Flag:
    """How one field appears on the command line, where it differs from ``--field-name``.

    Attributes:
        names: the flag and its aliases, e.g. ``("--confidence",)``.
        parse: turns the text into the value (e.g. ``parse_size``); one value per flag then.
        metavar: what the help shows for the value.
        show: how the help writes the default (e.g. ``800x600``).
    """

    names: tuple[str, ...] = ()
    parse: Callable[[str], Any] | None = None
    metavar: str | tuple[str, ...] | None = None
    show: Callable[[Any], str] | None = None


def strip_markup(text: str) -> str:
    """Docstring text without reST roles (``:class:`X``` -> X) or literal quotes; layout kept."""
    return re.sub(r":[a-z]+:`~?([^`]*)`", r"\1", text).replace("``", "")


def plain(text: str) -> str:
    """Docstring text as one line of help prose (``%`` escaped for argparse)."""
    return " ".join(strip_markup(text).split()).rstrip(".").replace("%", "%%")


@cache
def field_help(cls: type) -> dict[str, str]:
    """``field name -> help``: the docstring under each field of the dataclass ``cls`` and its bases."""
    helps: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if dataclasses.is_dataclass(klass):
            helps.update(_attribute_docstrings(klass))
    return helps


def _attribute_docstrings(klass: type) -> dict[str, str]:
    body = ast.parse(textwrap.dedent(inspect.getsource(klass))).body[0].body
    helps = {}
    for node, following in zip(body, body[1:]):
        if (isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name)
                and isinstance(following, ast.Expr) and isinstance(following.value, ast.Constant)
                and isinstance(following.value.value, str)):
            helps[node.target.id] = " ".join(following.value.value.split())
    return helps


def option_fields(cls: type) -> list[dataclasses.Field]:
    """The fields of ``cls`` that are flags: every field except nested options dataclasses."""
    hints = typing.get_type_hints(cls)
    return [f for f in dataclasses.fields(cls) if not dataclasses.is_dataclass(_unwrap_optional(hints[f.name])[0])]


def add_option_flags(parser, cls: type, *, base: Any = None, set_defaults: bool = True,
                     notes: Mapping[str, str] | None = None, flags: Mapping[str, Flag] | None = None,
                     skip: Iterable[str] = (), prefix: str = "") -> None:
    """One flag per field of the dataclass ``cls`` on ``parser`` (a parser or an argument group).

    ``base``: an instance whose values are the flags' defaults, shown in the help and, with
    ``set_defaults``, in the parsed arguments. Otherwise a flag not given stays out of the parsed
    arguments, so that only given flags override what the command starts from (a preset, a config
    file). ``notes``: per field, the text that replaces ``(default: ...)``, e.g. the presets' values.
    ``prefix`` keeps nested options apart (``dtu``).
    """
    hints = typing.get_type_hints(cls)
    helps, notes, flags = field_help(cls), notes or {}, flags or {}
    for field in option_fields(cls):
        if field.name in skip:
            continue
        flag = flags.get(field.name, Flag())
        names = flag.names or ("--" + field.name.replace("_", "-"),)
        shown = None if base is None else getattr(base, field.name)
        default = shown if base is not None and set_defaults else argparse.SUPPRESS
        text = helps.get(field.name, field.name.replace("_", " "))
        note = notes.get(field.name) or ("" if shown is None else f"default: {(flag.show or show_value)(shown)}")
        help_text = plain(text) + (f" ({plain(note)})" if note else "")
        kwargs = _value_kwargs(hints[field.name], flag)
        action = parser.add_argument(*names, dest=_dest(prefix, field.name), default=default, help=help_text, **kwargs)
        action.shows_default = True
        action.option_field = f"{cls.__name__}.{field.name}"  # read by docs/architecture.md's flag table


def given_options(args: argparse.Namespace, cls: type, prefix: str = "") -> dict[str, Any]:
    """The values of ``cls``'s flags in ``args`` (those given, or all where the flags have defaults)."""
    hints = typing.get_type_hints(cls)
    values = {}
    for field in option_fields(cls):
        dest = _dest(prefix, field.name)
        if hasattr(args, dest):
            values[field.name] = _as_field_value(getattr(args, dest), hints[field.name])
    return values


def show_value(value: Any) -> str:
    """A default as the command line writes it."""
    if isinstance(value, (list, tuple)):
        return " ".join(show_value(item) for item in value)
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _dest(prefix: str, name: str) -> str:
    return f"{prefix}{_DEST_SEPARATOR}{name}" if prefix else name


def _unwrap_optional(annotation) -> tuple[Any, bool]:
    """``(inner type, may be None)`` of ``X | None`` annotations."""
    if isinstance(annotation, types.UnionType) or typing.get_origin(annotation) is typing.Union:
        inner = [arg for arg in typing.get_args(annotation) if arg is not type(None)]
        return inner[0], len(inner) < len(typing.get_args(annotation))
    return annotation, False


def _optional(parse: Callable[[str], Any], words: tuple[str, ...] = NONE_WORDS) -> Callable[[str], Any]:
    """A parser that reads ``none``/``null`` (and for lists ``all``) as None."""

    def parse_optional(text: str):
        return None if text.lower() in words else parse(text)

    parse_optional.__name__ = getattr(parse, "__name__", "value")  # argparse names it in its errors
    return parse_optional


def _value_kwargs(annotation, flag: Flag) -> dict[str, Any]:
    """``add_argument`` keywords for a field of type ``annotation``."""
    inner, optional = _unwrap_optional(annotation)
    origin = typing.get_origin(inner)
    if flag.parse is not None:
        return {"type": _optional(flag.parse) if optional else flag.parse, "metavar": flag.metavar}
    if inner is bool:
        return {"action": argparse.BooleanOptionalAction}
    if origin is typing.Literal:
        choices = typing.get_args(inner)
        return {"choices": choices + (NONE_WORDS[:1] if optional else ()), "metavar": flag.metavar}
    if origin in (list, tuple):
        items = [arg for arg in typing.get_args(inner) if arg is not Ellipsis]
        item = items[0] if items else str
        fixed = len(items) if origin is tuple and Ellipsis not in typing.get_args(inner) else "+"
        parse = _optional(item, ("all",) + NONE_WORDS) if optional else item
        metavar = flag.metavar or item.__name__.upper() + ("|all" if optional else "")
        return {"type": parse, "nargs": fixed, "metavar": metavar}
    parse = _optional(inner) if optional else inner
    return {"type": parse, "metavar": flag.metavar or METAVARS.get(inner, getattr(inner, "__name__", "VALUE").upper())}


def _as_field_value(value: Any, annotation) -> Any:
    """A parsed flag value in the field's own form (tuples for tuples, None for ``all``)."""
    inner, optional = _unwrap_optional(annotation)
    if isinstance(value, list):
        if optional and any(item is None for item in value):
            return None
        if typing.get_origin(inner) is tuple:
            return tuple(value)
    if optional and value == NONE_WORDS[0] and typing.get_origin(inner) is typing.Literal:
        return None
    return value
