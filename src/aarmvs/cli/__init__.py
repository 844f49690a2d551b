"""Command-line entry point ``aarmvs``.

Every module in this package that defines ``register(subparsers)`` adds one subcommand; the
subcommand's parser gets ``func`` set to a callable taking the parsed arguments and returning an
exit code. At module level a command imports only the options dataclasses its flags are built
from (:mod:`aarmvs.cli._options`), whose modules load neither torch nor numpy; the work's own
modules are imported inside the run functions, so ``aarmvs --help`` answers at once.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

from aarmvs import __version__
from aarmvs.errors import AarmvsError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="aarmvs",
        description="AA-RMVSNet multi-view stereo: depth maps, fusion, evaluation, training.",
    )
    parser.add_argument("--version", action="version", version=f"aarmvs {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 1
    try:
        return int(args.func(args) or 0)
    except AarmvsError as error:
        print(f"aarmvs {args.command}: error: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"aarmvs {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
