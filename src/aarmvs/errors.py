"""The one exception type for problems a user can fix (bad files, bad options).

The CLI prints its message as one line and exits with status 2; everything else is a bug.
"""

from __future__ import annotations

from pathlib import Path


class AarmvsError(Exception):
    """A user-facing error whose message names the file or view and what is wrong."""


def file_error(path: str | Path, problem: str) -> AarmvsError:
    """An error about one file: ``"<path>: <problem>"``."""
    return AarmvsError(f"{path}: {problem}")
