"""Opening the tool's own files without following symbolic links (its lock, logs, manifests, journals)."""

from __future__ import annotations

import errno
import os
from pathlib import Path

from aarmvs.errors import file_error


def open_no_follow(path: Path, flags: int, mode: int = 0o666) -> int:
    """``os.open`` that refuses a symlink at ``path`` with one line (``O_NOFOLLOW``)."""
    try:
        return os.open(path, flags | os.O_NOFOLLOW | getattr(os, "O_CLOEXEC", 0), mode)
    except OSError as error:
        if error.errno == errno.ELOOP:
            raise file_error(path, "is a symbolic link; aarmvs does not follow links for its own files, "
                             "remove it") from None
        raise


def refuse_symlink(path: Path) -> None:
    """One line when ``path`` is a symbolic link (for folders the tool creates or moves)."""
    if path.is_symlink():
        raise file_error(path, "is a symbolic link; aarmvs does not follow links for its own files, remove it")
