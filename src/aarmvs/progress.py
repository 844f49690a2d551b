"""Progress reporting for the pipeline: tqdm bars over views and stages, and stage timings.

Bars go to stderr (so stdout stays for results) and are silent when ``enabled`` is false, e.g. on
every rank but the first in a distributed run or when the caller asked for quiet output.
"""

from __future__ import annotations

import os
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Iterable, Iterator, TextIO, TypeVar

from tqdm import tqdm

from aarmvs.files import open_no_follow

T = TypeVar("T")


def format_seconds(seconds: float) -> str:
    """``"45 s"``, ``"12 min"``, ``"2.5 h"``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.0f} min"
    return f"{seconds / 3600:.1f} h"


def progress_bar(items: Iterable[T], total: int | None = None, desc: str = "", enabled: bool = True,
                 unit: str = "view") -> Iterator[T]:
    """Iterates ``items`` with a tqdm bar (elapsed time and time remaining) when ``enabled``."""
    return iter(tqdm(items, total=total, **_bar_style(desc, enabled, unit)))


def progress_counter(total: int, desc: str = "", enabled: bool = True, unit: str = "view") -> tqdm:
    """A tqdm bar that the caller advances with ``update(n)`` (work finishing elsewhere, e.g. in workers)."""
    return tqdm(total=total, **_bar_style(desc, enabled, unit))


def _bar_style(desc: str, enabled: bool, unit: str) -> dict:
    """The pipeline's bar settings: on stderr (looked up now, so that redirections apply), erased when done."""
    return dict(desc=desc, unit=unit, disable=not enabled, file=sys.stderr, dynamic_ncols=True, leave=False)


@dataclass
class StageTimer:
    """Wall-clock seconds per named stage, in the order the stages ran."""

    seconds: dict[str, float] = field(default_factory=dict)

    @contextmanager
    def stage(self, name: str) -> Iterator[None]:
        """Times the enclosed block (adding to earlier time spent in the same stage)."""
        start = time.perf_counter()
        try:
            yield
        finally:
            self.seconds[name] = self.seconds.get(name, 0.0) + time.perf_counter() - start

    @property
    def total(self) -> float:
        """All stages together."""
        return sum(self.seconds.values())

    def summary(self) -> str:
        """``"depth 12.3 s, fusion 4.5 s"``."""
        return ", ".join(f"{name} {value:.1f} s" for name, value in self.seconds.items())


@dataclass
class _LogFile:
    """A log file, or the lines meant for it while it is not yet opened (see :func:`log_file`)."""

    path: Path
    lines: list[str] = field(default_factory=list)
    handle: TextIO | None = None

    def open(self) -> None:
        if self.handle is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.handle = os.fdopen(open_no_follow(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT), "a",
                                    encoding="utf-8")
            self.write("".join(self.lines))
            self.lines.clear()

    def write(self, text: str) -> None:
        if self.handle is None:
            self.lines.append(text)
        else:
            self.handle.write(text)
            self.handle.flush()


_LOG_FILES: list[_LogFile] = []


@contextmanager
def log_file(path: Path, deferred: bool = False) -> Iterator[None]:
    """While open, every :func:`log` and :func:`note` line is also appended to ``path`` (even when quiet).

    ``deferred``: the lines are kept until :func:`open_log_files` (the run's first write to its output), so
    that a run failing its checks leaves no log behind. The file is never written through a symlink.
    """
    entry = _LogFile(Path(path))
    entry.write(f"--- {datetime.now().isoformat(timespec='seconds')}\n")
    if not deferred:
        entry.open()
    _LOG_FILES.append(entry)
    try:
        yield
    finally:
        _LOG_FILES.remove(entry)
        if entry.handle is not None:
            entry.handle.close()


def open_log_files() -> None:
    """Opens the deferred log files (writing the lines kept so far)."""
    for entry in _LOG_FILES:
        entry.open()


def note(message: str) -> None:
    """Writes ``message`` to the open log files only."""
    for entry in _LOG_FILES:
        entry.write(message + "\n")


def log(message: str, enabled: bool = True) -> None:
    """Prints a status line to stderr without breaking an active tqdm bar (and notes it in the log files)."""
    if enabled:
        tqdm.write(message, file=sys.stderr)
    note(message)
