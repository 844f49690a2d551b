"""Command-line entry point ``aarmvs``.

Every module in this package that defines ``register(subparsers)`` adds one subcommand; the
subcommand's parser gets ``func`` set to a callable taking the parsed arguments and returning an
exit code. At module level a command imports only the options dataclasses its flags are built
from (:mod:`aarmvs.cli._options`), whose modules load neither torch nor numpy; the work's own
modules are imported inside the run functions, so ``aarmvs --help`` answers at once.

Errors a user can fix (:class:`aarmvs.errors.AarmvsError`, and operating-system errors such as a full
disk or a read-only folder) print one line naming the file and the cause and exit with 2; ``--verbose``
(before or after the command) or ``AARMVS_TRACEBACK=1`` prints the traceback too. Anything else is a bug
and shows its traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import sys
import traceback
from pathlib import Path

from aarmvs import __version__
from aarmvs.errors import AarmvsError
from aarmvs.limits import MAX_IMAGE_PIXELS

#: Read by aarmvs.io.images (kept here too, so that ``--help`` loads no numpy).
MAX_PIXELS_ENV = "AARMVS_MAX_IMAGE_PIXELS"


#: Set to 1 to print the traceback of user-facing errors too (as ``--verbose`` does), for bug reports.
TRACEBACK_ENV = "AARMVS_TRACEBACK"
VERBOSE_HELP = f"on an error, print the traceback too (for bug reports; or set {TRACEBACK_ENV}=1)"
MAX_PIXELS_HELP = (f"read image files of up to N pixels ({MAX_IMAGE_PIXELS:,} unless set; larger ones are refused "
                   f"before decoding, as decompression bombs; or set {MAX_PIXELS_ENV})")


class OneLineParser(argparse.ArgumentParser):
    """A parser whose errors are one line (the message and where the options are listed), not the usage."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(
        prog="aarmvs",
        description="AA-RMVSNet multi-view stereo: depth maps, fusion, evaluation, training.",
    )
    parser.add_argument("--version", action="version", version=f"aarmvs {__version__}")
    parser.add_argument("--verbose", action="store_true", help=VERBOSE_HELP)
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        register = getattr(module, "register", None)
        if register is not None:
            register(subparsers)
    parser.add_argument("--max-image-pixels", type=_positive_int, default=None, metavar="N", help=MAX_PIXELS_HELP)
    for command in _subcommand_parsers(parser):
        if "--verbose" not in command._option_string_actions:  # a command's own --verbose also adds the traceback
            command.add_argument("--verbose", action="store_true", default=argparse.SUPPRESS, help=VERBOSE_HELP)
        command.add_argument("--max-image-pixels", type=_positive_int, default=argparse.SUPPRESS, metavar="N",
                             help=MAX_PIXELS_HELP)
    return parser


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive number of pixels, got {text!r}")
    return value


def _subcommand_parsers(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    """Every (nested) subcommand's parser, so that ``--verbose`` may follow the command too."""
    found = []
    for action in parser._actions:  # argparse has no public walk over subparsers
        if isinstance(action, argparse._SubParsersAction):
            for child in dict.fromkeys(action.choices.values()):
                found.extend([child, *_subcommand_parsers(child)])
    return found


def os_error_message(error: OSError, output: str | Path | None = None) -> str:
    """``<path>: <cause>`` of an operating-system error (a full disk, a read-only or missing folder); an
    error that names no file is about the command's ``output``, when it has one."""
    cause = error.strerror or str(error) or type(error).__name__
    if isinstance(error, (FileExistsError, NotADirectoryError)) and error.filename and Path(error.filename).is_file():
        cause = "is a file, where a folder is needed"
    if error.filename is None:
        return f"{output}: {cause} (while writing there)" if output is not None else cause
    target = f"{error.filename} -> {error.filename2}" if error.filename2 else str(error.filename)
    return f"{target}: {cause}"


def main(argv: list[str] | None = None) -> int:
    """Runs ``aarmvs ARGV`` and returns its exit code. Called as the program itself (``argv`` None: the
    ``aarmvs`` script, ``python -m aarmvs.cli``), it ends the process as soon as the command is done
    (:func:`exit_at_once`)."""
    code = run_command(argv)
    if argv is None:
        exit_at_once(code)
    return code


def exit_at_once(code: int) -> None:
    """Ends the process with ``code`` after the exit handlers (``atexit``: worker processes, finalizers)
    and with the output flushed, but without the interpreter's teardown: collecting and freeing every
    object of torch, numba and the network costs about 1 CPU second on a Zen 1 core (several seconds of
    waiting for a Ctrl-C on a busy machine) and writes nothing. Every file and lock of a command is closed
    by its own ``with`` blocks before this. While another (non-daemon) thread runs, the process ends as
    usual, after it."""
    import atexit
    import threading

    if any(thread.is_alive() and not thread.daemon for thread in threading.enumerate()
           if thread is not threading.main_thread()):
        return
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed or broken pipe: nothing more can reach it
            pass
    os._exit(code)


def run_command(argv: list[str] | None = None) -> int:
    """``aarmvs ARGV`` (default: the process's arguments): the exit code; user errors as one line."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 1
    verbose = args.verbose or os.environ.get(TRACEBACK_ENV, "") not in ("", "0")
    earlier = os.environ.get(MAX_PIXELS_ENV)
    if args.max_image_pixels is not None:  # the environment carries it to worker processes too
        os.environ[MAX_PIXELS_ENV] = str(args.max_image_pixels)
    try:
        return int(args.func(args) or 0)
    except (AarmvsError, OSError) as error:
        if verbose:
            traceback.print_exc()
        output = getattr(args, "output", None) or getattr(args, "out_dir", None)
        message = os_error_message(error, output) if isinstance(error, OSError) else str(error)
        print(f"aarmvs {args.command}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"aarmvs {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        if earlier is None:
            os.environ.pop(MAX_PIXELS_ENV, None)
        else:
            os.environ[MAX_PIXELS_ENV] = earlier


if __name__ == "__main__":
    sys.exit(main())
