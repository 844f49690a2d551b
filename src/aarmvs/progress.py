"""Progress reporting for the pipeline: tqdm bars over views and stages, and stage timings.

Bars go to stderr (so stdout stays for results) and are silent when ``enabled`` is false, e.g. on
every rank but the first in a distributed run or when the caller asked for quiet output.
"""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Iterable, Iterator, TextIO, TypeVar

from tqdm import tqdm

T = TypeVar("T")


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


_LOG_FILES: list[TextIO] = []


@contextmanager
def log_file(path: Path) -> Iterator[None]:
    """While open, every :func:`log` and :func:`note` line is also appended to ``path`` (even when quiet)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a", encoding="utf-8") as handle:
        handle.write(f"--- {datetime.now().isoformat(timespec='seconds')}\n")
        _LOG_FILES.append(handle)
        try:
            yield
        finally:
            _LOG_FILES.remove(handle)


def note(message: str) -> None:
    """Writes ``message`` to the open log files only."""
    for handle in _LOG_FILES:
        handle.write(message + "\n")
        handle.flush()


def log(message: str, enabled: bool = True) -> None:
    """Prints a status line to stderr without breaking an active tqdm bar (and notes it in the log files)."""
    if enabled:
        tqdm.write(message, file=sys.stderr)
    note(message)
