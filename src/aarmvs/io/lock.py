"""One run at a time per output folder: an advisory lock file, ``OUT/.aarmvs.lock``.

The file holds the owner's pid, host, command and start time (JSON) and is ``flock``-ed while the run
lasts; the kernel releases that lock when the process ends, however it ends. A second run into the
same folder stops at once with one line naming the owner. A lock file left by a process that is gone
(killed, machine rebooted) is stale: the kernel lock is free although the file names an owner. On the
same host it is taken over, with a note; one from another host is not (a network filesystem may not
carry the kernel lock between hosts), and the message says which file to remove if that run is gone.
Holding the lock, the run then removes the temporary files that earlier, killed runs of aarmvs left
in the folder and recorded in its journal (see :func:`aarmvs.io.manifest.remove_recorded_temporaries`).
The lock file is opened with ``O_NOFOLLOW``: a symlink planted at its name is refused, never written through.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import sys
import time
from pathlib import Path
from typing import Iterator

from aarmvs.errors import file_error
from aarmvs.files import open_no_follow
from aarmvs.io.manifest import (JOURNAL_NAME, MANIFEST_NAME, foreign_entries, read_manifest,
                                remove_recorded_temporaries)

LOCK_NAME = ".aarmvs.lock"


def lock_path(folder: str | Path) -> Path:
    """The lock file of output ``folder``."""
    return Path(folder) / LOCK_NAME


def _owner_record(command: str) -> dict:
    return {"pid": os.getpid(), "host": socket.gethostname(), "command": command,
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z")}


def _read_owner(handle) -> dict:
    """The owner recorded in an open lock file ({} when empty or unreadable)."""
    handle.seek(0)
    try:
        owner = json.loads(handle.read() or "{}")
    except ValueError:
        return {}
    return owner if isinstance(owner, dict) else {}


def _describe(owner: dict) -> str:
    if not owner:
        return "another process"
    return (f"'aarmvs {owner.get('command', '?')}' (pid {owner.get('pid', '?')} on host {owner.get('host', '?')}, "
            f"started {owner.get('started', '?')})")


def _open_locked(path: Path):
    """The lock file opened and ``flock``-ed by this process, or raises naming its owner."""
    while True:
        try:
            handle = os.fdopen(open_no_follow(path, os.O_RDWR | os.O_CREAT | os.O_APPEND, 0o666), "a+")
        except OSError as error:
            raise file_error(path, f"cannot create the lock file ({error.strerror})") from None
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = _read_owner(handle)
            handle.close()
            raise file_error(path.parent, f"in use by {_describe(owner)}; wait for it to finish or use another "
                             "output folder") from None
        # The previous owner may have removed the file between our open and our flock: retry on the new one.
        try:
            same = os.stat(path).st_ino == os.fstat(handle.fileno()).st_ino
        except FileNotFoundError:
            same = False
        if same:
            return handle
        handle.close()


def _take_over(handle, path: Path, command: str) -> None:
    """Writes this process as the owner; notes (or refuses) a stale owner left in the file."""
    owner = _read_owner(handle)
    if owner:
        if owner.get("host") not in (None, socket.gethostname()):  # its kernel lock may not reach this host
            handle.close()
            raise file_error(path, f"left by {_describe(owner)}, which this host cannot check; if that run is "
                             "gone, remove this file")
        print(f"aarmvs {command}: {path.parent}: taking over the stale lock of {_describe(owner)}", file=sys.stderr)
    try:
        handle.seek(0)
        handle.truncate()
        handle.write(json.dumps(_owner_record(command)) + "\n")
        handle.flush()
    except OSError as error:
        handle.close()
        raise file_error(path, f"cannot write the lock file ({error.strerror or error})") from None


@contextlib.contextmanager
def output_lock(folder: str | Path, command: str) -> Iterator[Path]:
    """Holds the lock of output ``folder`` (created if needed) for the ``with`` block, having removed the
    stale temporary files of earlier runs in it; yields the folder."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise file_error(folder, "the output path is a file, not a folder")
    created = not folder.exists()
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise file_error(folder, f"cannot create the output folder ({error.strerror})") from None
    path = lock_path(folder)
    marked = read_manifest(folder) is not None
    try:
        handle = _open_locked(path)
    except BaseException:
        _forget(folder, created, marked)
        raise
    try:
        _take_over(handle, path, command)
        remove_recorded_temporaries(folder)
        yield folder
    except BaseException:
        _release(handle, path)
        _forget(folder, created, marked)
        raise
    _release(handle, path)


def _forget(folder: Path, created: bool, marked: bool) -> None:
    """After a run that failed before writing any output: removes the manifest it wrote, and the folder
    if it made it, so that the folder is as before (a run that wrote something keeps its manifest)."""
    if foreign_entries(folder):
        return
    if not marked:
        for name in (MANIFEST_NAME, JOURNAL_NAME):  # another run's lock file stays where it is
            with contextlib.suppress(FileNotFoundError):
                (folder / name).unlink()
    if created and not any(folder.iterdir()):
        folder.rmdir()


def _release(handle, path: Path) -> None:
    if not handle.closed:
        remove_recorded_temporaries(path.parent)  # this run's writers are done: what is left of them goes
        with contextlib.suppress(FileNotFoundError):
            path.unlink()  # while still holding the flock, so no waiting run sees a half-released lock
        with contextlib.suppress(OSError):  # the file is gone: a failed flush of its buffer loses nothing
            handle.close()


@contextlib.contextmanager
def main_rank_output_lock(folder: str | Path, command: str, context) -> Iterator[Path]:
    """:func:`output_lock` held by the main rank of ``context`` (an :class:`aarmvs.distributed.DistributedContext`)
    for the block; when it cannot be taken, every rank stops (the main one with the reason)."""
    with contextlib.ExitStack() as stack:
        error: BaseException | None = None
        if context.is_main:
            try:
                stack.enter_context(output_lock(folder, command))
            except BaseException as caught:  # noqa: BLE001 - re-raised after the other ranks are told
                error = caught
        if not context.agree(error is None):
            raise error or file_error(folder, "rank 0 could not lock the output folder (see its message above)")
        yield Path(folder)
