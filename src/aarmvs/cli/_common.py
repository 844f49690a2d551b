"""Helpers shared by the subcommands."""

from __future__ import annotations

import argparse

from aarmvs.cli._options import strip_markup
from aarmvs.errors import AarmvsError
from aarmvs.pipeline.depth.options import parse_workers as check_workers


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Shows each option's default in ``--help``, except where there is none to show.

    No default is written for required arguments, unset (None) and off (False) values, and flags
    built from options dataclasses, whose help already says it (see :mod:`aarmvs.cli._options`).
    """

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        silent = action.required or action.default in (None, False, argparse.SUPPRESS) or not action.option_strings
        if silent or getattr(action, "shows_default", False) or "%(default)" in text:
            return text
        return f"{text} (default: %(default)s)"


def add_command(subparsers, name: str, help_text: str, description: str | None = None, epilog: str | None = None):
    """Adds one subcommand whose --help lists defaults; docstring markup is dropped from the texts."""
    return subparsers.add_parser(
        name, help=help_text, description=strip_markup(description or help_text),
        epilog=strip_markup(epilog) if epilog else None, formatter_class=HelpFormatter,
    )


def group_first(parser: argparse.ArgumentParser, title: str, flags: tuple[str, ...], rest: str) -> None:
    """Moves the options named by ``flags`` (in that order) into a group ``title`` shown first in ``--help``,
    and the group of the options left in the parser's own list to ``rest``."""
    basic = parser.add_argument_group(title)
    by_flag = {name: action for action in parser._actions for name in action.option_strings}
    for flag in flags:
        action = by_flag[flag]
        for group in parser._action_groups:
            if action in group._group_actions and group is not basic:
                group._group_actions.remove(action)
        basic._group_actions.append(action)
    parser._action_groups.remove(basic)
    parser._action_groups.insert(1, basic)  # after the positional arguments
    parser._optionals.title = rest


def parse_size(text: str) -> tuple[int, int]:
    """Parses ``WxH`` into ``(width, height)``."""
    try:
        width, height = (int(part) for part in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from None
    if width <= 0 or height <= 0:
        raise argparse.ArgumentTypeError(f"size must be positive, got {text!r}")
    return width, height


def show_size(size: tuple[int, int]) -> str:
    """``(width, height)`` as ``WxH``, the form :func:`parse_size` reads."""
    return f"{size[0]}x{size[1]}"


def parse_id_list(text: str) -> list[int]:
    """Parses ``0,24`` or ``0-5,10`` into a list of view ids; empty lists and reversed ranges are refused."""
    ids: list[int] = []
    try:
        for part in text.split(","):
            if "-" in part.strip()[1:]:
                first, last = (int(x) for x in part.strip().split("-"))
                if last < first:
                    raise argparse.ArgumentTypeError(f"the range {part.strip()} is reversed (write {last}-{first})")
                ids.extend(range(first, last + 1))
            elif part.strip():
                ids.append(int(part))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected ids like 0,24 or 0-5, got {text!r}") from None
    if not ids:
        raise argparse.ArgumentTypeError(f"names no view ids, got {text!r}")
    if min(ids) < 0:
        raise argparse.ArgumentTypeError(f"view ids are not negative, got {text!r}")
    return ids


def parse_workers(text: str) -> int | str:
    """Parses ``auto`` or a positive worker count."""
    try:
        return check_workers(text.strip().lower())
    except AarmvsError as error:
        raise argparse.ArgumentTypeError(str(error).removeprefix("--workers ")) from None
