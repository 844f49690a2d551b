"""Native work that may crash (COLMAP aborting on a foreign file) run in a child process, whose death
becomes one line naming the file instead of ending the command with a C++ stack or a core dump.

The child is spawned (a fresh interpreter: no forked threads or locks), runs one module-level function
and sends back its error, if any; the parent's ``atomic_folder`` cleanup then runs as for any error,
so no staging folder is left behind.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import tempfile
from pathlib import Path
from typing import Any, Callable

from aarmvs.errors import AarmvsError, file_error


def run_in_child(function: Callable[..., None], args: tuple[Any, ...], blame: Path, what: str) -> None:
    """``function(*args)`` in a spawned process; raises :class:`AarmvsError` naming ``blame`` when the
    child raises or is killed by a signal (``what`` says what it was doing). The child's own output
    (COLMAP's log, a crash's stack) goes to a temporary file, whose reason line ends the message."""
    context = multiprocessing.get_context("spawn")
    errors = context.SimpleQueue()
    with tempfile.TemporaryDirectory(prefix="aarmvs-child-") as folder:
        log = Path(folder) / "output.txt"
        child = context.Process(target=_run, args=(function, args, errors, str(log)), daemon=True)
        child.start()
        try:
            child.join()
        except KeyboardInterrupt:
            child.terminate()
            child.join()
            raise
        reason = _reason(log)
    if not errors.empty():
        raise file_error(blame, f"{what} failed ({errors.get()})")
    if child.exitcode:
        cause = _signal_name(-child.exitcode) if child.exitcode < 0 else f"exit status {child.exitcode}"
        raise file_error(blame, f"{what} crashed ({cause}{': ' + reason if reason else ''})")


def _reason(log: Path, width: int = 200) -> str:
    """The line of a native crash that says why (a failed check, an uncaught exception), shortened."""
    try:
        lines = log.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    for marker in ("Check failed:", "what():"):
        for line in lines:
            if marker in line:
                text = line[line.index(marker):].removeprefix("what():").strip()
                return text if len(text) <= width else text[: width - 3] + "..."
    return ""


def _run(function: Callable[..., None], args: tuple[Any, ...], errors, log: str) -> None:
    descriptor = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.dup2(descriptor, 1)
    os.dup2(descriptor, 2)
    try:
        function(*args)
    except AarmvsError as error:
        errors.put(str(error))
    except Exception as error:  # noqa: BLE001 - any failure of the native call is reported by the parent
        errors.put(f"{type(error).__name__}: {str(error).splitlines()[0] if str(error) else ''}".rstrip(": "))


def _signal_name(number: int) -> str:
    try:
        return signal.Signals(number).name
    except ValueError:
        return f"signal {number}"
