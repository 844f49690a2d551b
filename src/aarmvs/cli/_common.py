"""Helpers shared by the subcommands."""

from __future__ import annotations

import argparse


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Shows every option's default in ``--help``."""


def add_command(subparsers, name: str, help_text: str, description: str | None = None):
    """Adds one subcommand whose --help lists defaults."""
    return subparsers.add_parser(
        name, help=help_text, description=description or help_text, formatter_class=HelpFormatter
    )


def parse_size(text: str) -> tuple[int, int]:
    """Parses ``WxH`` into ``(width, height)``."""
    try:
        width, height = (int(part) for part in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected WIDTHxHEIGHT, got {text!r}") from None
    if width <= 0 or height <= 0:
        raise argparse.ArgumentTypeError(f"size must be positive, got {text!r}")
    return width, height


def parse_id_list(text: str) -> list[int]:
    """Parses ``0,24`` or ``0-5,10`` into a list of view ids."""
    ids: list[int] = []
    try:
        for part in text.split(","):
            if "-" in part:
                first, last = (int(x) for x in part.split("-"))
                ids.extend(range(first, last + 1))
            elif part.strip():
                ids.append(int(part))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected ids like 0,24 or 0-5, got {text!r}") from None
    return ids


def parse_workers(text: str) -> int | str:
    """Parses ``auto`` or a positive worker count."""
    from aarmvs.errors import AarmvsError
    from aarmvs.pipeline.depth.workers import parse_workers as check

    try:
        return check(text.strip().lower())
    except AarmvsError as error:
        raise argparse.ArgumentTypeError(str(error).removeprefix("--workers ")) from None
