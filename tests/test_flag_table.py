"""docs/architecture.md's table "flag -> options field -> where it acts", generated from the parsers.

Every flag of every command is a row: the options dataclass field it sets (flags built by
:mod:`aarmvs.cli._options` record it) and the modules that read that field, found by reading the
code (``ast``): the modules of the options' own folder that read ``.field``, else those of the folder
above, and so on. A flag that sets no field acts in its command's module. The test fails when the table
in the docs differs; ``python -m tests.test_flag_table`` rewrites it.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import re
import sys
from functools import cache
from pathlib import Path

from tests.support import ROOT

PACKAGE = ROOT / "src" / "aarmvs"
ARCHITECTURE = ROOT / "docs" / "architecture.md"
BEGIN, END = "<!-- flag table: python -m tests.test_flag_table -->\n", "<!-- /flag table -->\n"
#: Flags every command has (``--help``, ``--verbose``): not rows.
COMMON = {"-h", "--verbose"}


@cache
def attribute_reads(path: Path) -> frozenset[str]:
    """The attribute names that ``path`` reads (``x.name`` and ``getattr(x, "name", ...)``)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Attribute):
            names.add(node.attr)
        elif (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "getattr"
              and len(node.args) > 1 and isinstance(node.args[1], ast.Constant)):
            names.add(node.args[1].value)
    return frozenset(names)


def acting_modules(options_class: type, field: str) -> list[str]:
    """The modules that read ``field``: those of the options' folder, else the nearest folder above that has any
    (not the command line's modules nor options modules, which carry the value); else the options' module
    itself, where it turns the value into others (e.g. a scene name into a threshold)."""
    module = PACKAGE.parent.joinpath(*options_class.__module__.split(".")).with_suffix(".py")
    folder = module.parent
    while folder != PACKAGE.parent:
        found = [path for path in sorted(folder.rglob("*.py"))
                 if "cli" not in path.relative_to(PACKAGE).parts and path.name != "options.py"
                 and "__pycache__" not in path.parts and field in attribute_reads(path)]
        if found:
            return [str(path.relative_to(PACKAGE)) for path in found]
        folder = folder.parent
    return [str(module.relative_to(PACKAGE))] if field in attribute_reads(module) else []


def options_classes() -> dict[str, type]:
    """Every options dataclass the parsers name, by class name (imported from the commands' modules)."""
    classes = {}
    for path in sorted((PACKAGE / "cli").glob("[a-z]*.py")):
        module = importlib.import_module(f"aarmvs.cli.{path.stem}")
        classes.update({name: value for name, value in vars(module).items()
                        if isinstance(value, type) and hasattr(value, "__dataclass_fields__")})
    return classes


def command_parsers() -> dict[str, argparse.ArgumentParser]:
    from aarmvs.cli import _subcommand_parsers, build_parser

    return {parser.prog.removeprefix("aarmvs ").strip(): parser for parser in _subcommand_parsers(build_parser())}


def flag_rows() -> list[tuple[str, str, str, str]]:
    """``(command, flags, field, where it acts)`` for every flag of every command."""
    classes, rows = options_classes(), []
    for command, parser in sorted(command_parsers().items()):
        for action in parser._actions:  # argparse has no public list of a parser's actions
            names = [name for name in action.option_strings if name not in COMMON]
            if not names or isinstance(action, (argparse._SubParsersAction, argparse._HelpAction)):
                continue
            field = getattr(action, "option_field", None)
            if field:
                class_name, name = field.split(".")
                where = acting_modules(classes[class_name], name) if class_name in classes else []
            else:
                where = [f"cli/{command.split()[0].replace('import', 'import_scene')}.py"]
            rows.append((command, ", ".join(f"`{n}`" for n in names), f"`{field}`" if field else "-",
                         ", ".join(f"`{w}`" for w in where) or "-"))
    return rows


def flag_table() -> str:
    lines = ["| command | flag | options field | where it acts |", "| --- | --- | --- | --- |"]
    lines += [f"| {' | '.join(row)} |" for row in flag_rows()]
    return "\n".join(lines) + "\n"


def documented_table(text: str) -> str | None:
    match = re.search(re.escape(BEGIN) + r"(.*?)" + re.escape(END), text, re.S)
    return match.group(1) if match else None


def test_the_flag_table_matches_the_parsers() -> None:
    written = documented_table(ARCHITECTURE.read_text())
    assert written is not None, f"docs/architecture.md lacks the block {BEGIN.strip()}"
    assert written == flag_table(), "docs/architecture.md's flag table is stale: python -m tests.test_flag_table"


def test_every_options_flag_names_where_it_acts() -> None:
    """A field no module reads would be a flag that does nothing."""
    idle = [row for row in flag_rows() if row[2] != "-" and row[3] == "-"]
    assert not idle, idle


def write_table() -> None:
    text = ARCHITECTURE.read_text()
    if documented_table(text) is None:
        sys.exit(f"{ARCHITECTURE}: no {BEGIN.strip()} ... {END.strip()} block to fill")
    start = text.index(BEGIN) + len(BEGIN)
    ARCHITECTURE.write_text(text[:start] + flag_table() + text[text.index(END, start):])


if __name__ == "__main__":
    write_table()
