"""Atomic file output: write to a temporary name in the same folder, then rename.

No run leaves a half-written file under the final name, even when it is killed midway. A run killed
between writing and renaming leaves a hidden temporary (``.NAME.<random>.tmp.SUFFIX``, a folder
``.NAME.tmp-<random>`` or ``.NAME.old-<random>``): readers skip these names (:func:`is_temporary`) and the
next run into the folder removes them, under the output lock. Only temporaries recorded in the output
folder's journal are removed, never files matched by name (:mod:`aarmvs.io.manifest`).
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import tempfile
from pathlib import Path
from typing import Iterator

from aarmvs.errors import AarmvsError, file_error
from aarmvs.io.manifest import JOURNAL_NAME, record_temporary

#: The names of this module's temporaries (``tempfile`` adds 8 random characters of ``[a-z0-9_]``):
#: ``.NAME.<random>.tmp[.SUFFIX]`` for files, ``.NAME.tmp-<random>`` and ``.NAME.old-<random>`` for folders.
_TEMPORARY_NAME = re.compile(r"^\..+\.([a-z0-9_]{8}\.tmp(\.[^.]+)?|(tmp|old)-[a-z0-9_]{8})$")


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yields a temporary path beside ``path``; renames it onto ``path`` if the block succeeds.

    The temporary name keeps the suffix, so writers that choose a format by suffix still work.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        handle, temporary = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=f".tmp{path.suffix}", dir=path.parent)
    except OSError as error:
        raise file_error(path, f"cannot write ({error.strerror or error})") from None
    os.close(handle)
    temporary_path = Path(temporary)
    try:
        record_temporary(temporary_path)
        yield temporary_path
        if temporary_path.exists():
            os.chmod(temporary_path, 0o666 & ~_current_umask())
        os.replace(temporary_path, path)
    except OSError as error:
        if error.filename not in (None, str(temporary_path)):
            raise  # about another file: its own message names it
        raise file_error(path, f"cannot write ({error.strerror or error})") from None
    finally:
        if temporary_path.exists():
            temporary_path.unlink()


@contextlib.contextmanager
def atomic_folder(path: str | Path) -> Iterator[Path]:
    """Yields an empty staging folder beside ``path``; on success it replaces ``path`` as a whole.

    An existing ``path`` is removed only after the swap, so a failed run leaves the old folder intact.
    """
    path = Path(os.path.abspath(path))  # "." has no name to stage beside
    path.parent.mkdir(parents=True, exist_ok=True)  # its error names the folder (or the file in the way)
    try:
        staging = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-", dir=path.parent))
    except OSError as error:  # named by the folder the user asked for, not the hidden staging name
        raise file_error(path, f"cannot write ({error.strerror or error})") from None
    staging.chmod(0o777 & ~_current_umask())  # mkdtemp makes it private; outputs are ordinary folders
    try:
        try:
            record_temporary(staging)
            yield staging
            with contextlib.suppress(FileNotFoundError):
                (staging / JOURNAL_NAME).unlink()  # its temporaries are all renamed or removed by now
            old = None
            if path.exists():
                old = Path(tempfile.mkdtemp(prefix=f".{path.name}.old-", dir=path.parent))
                record_temporary(old)
                os.replace(path, old / path.name)
            os.replace(staging, path)
            if old is not None:
                shutil.rmtree(old)
        except OSError as error:
            if error.filename is not None and not str(error.filename).startswith(str(staging)):
                raise  # about another file: its own message names it
            where = _final_name(error.filename, staging, path) if error.filename else path
            raise file_error(where, f"cannot write ({error.strerror or error})") from None
        except AarmvsError as error:  # a file inside the staging folder: named where it was to end up
            if str(staging) not in str(error):
                raise
            raise AarmvsError(str(error).replace(str(staging), str(path))) from None
    finally:
        if staging.exists():
            shutil.rmtree(staging)


def _final_name(name: str, staging: Path, path: Path) -> Path:
    """Where ``name`` (a path inside ``staging``) ends up once the staging folder becomes ``path``."""
    return path / Path(name).relative_to(staging)


def _current_umask() -> int:
    """The process umask (mkstemp creates files with mode 0600; outputs follow the umask instead)."""
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path: str | Path, text: str) -> None:
    """Writes ``text`` to ``path`` atomically."""
    with atomic_path(path) as temporary:
        temporary.write_text(text)


def is_temporary(path: str | Path) -> bool:
    """True for the names of the temporaries :func:`atomic_path` and :func:`atomic_folder` create."""
    return _TEMPORARY_NAME.match(Path(path).name) is not None


def visible_files(folder: str | Path, pattern: str = "*") -> list[Path]:
    """The files of ``folder`` matching ``pattern``, sorted, without temporaries of interrupted runs and
    without hidden files (names starting with a dot: an editor's or another tool's, never a result)."""
    return sorted(path for path in Path(folder).glob(pattern)
                  if path.is_file() and not path.name.startswith(".") and not is_temporary(path))
