"""Which folders are the tool's own: the output manifest, the output-path checks and the temporaries journal.

Every output folder aarmvs writes holds ``.aarmvs-output.json`` (its manifest: the kind of output, the
version that made it). A command writes only into a new folder, an empty one, or one whose manifest says
it holds the command's own kind of output (:func:`check_output_folder`); never into one of its inputs or
a folder above one, never where a file is. ``--overwrite`` replaces only such own outputs.

The temporaries that atomic writes create inside a folder with a manifest are recorded, one relative
path a line, in its ``.aarmvs-temporaries`` journal (:func:`record_temporary`) before they hold any data;
the next run (holding the folder's lock) removes exactly the recorded ones that are still there
(:func:`remove_recorded_temporaries`). Nothing is ever removed because of its name alone.

The manifest and the journal are opened with ``O_NOFOLLOW``: a symlink planted in their place is refused.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path
from typing import Iterable

from aarmvs.errors import file_error
from aarmvs.files import open_no_follow, refuse_symlink

MANIFEST_NAME = ".aarmvs-output.json"
JOURNAL_NAME = ".aarmvs-temporaries"
#: Names of the tool's own bookkeeping that do not make a folder "not empty" (the lock of a killed run).
BOOKKEEPING = (MANIFEST_NAME, JOURNAL_NAME, ".aarmvs.lock")
#: Kinds of output that share one layout, so that each command accepts the other's folder.
COMPATIBLE_KINDS = {"reconstruction": {"reconstruction", "depth"}, "depth": {"reconstruction", "depth"}}
#: How many folder levels above a temporary :func:`record_temporary` looks for the manifest (outputs
#: nest at most as ``previous/<key>/depth/``).
_LEVELS = 4
_FORMAT = 1


# The manifest ----------------------------------------------------------------------------------------
def read_manifest(folder: str | Path) -> dict | None:
    """The manifest of ``folder``, or None when it has none (or an unreadable one: then it is not ours)."""
    path = Path(folder) / MANIFEST_NAME
    try:
        handle = os.open(path, os.O_RDONLY | os.O_NOFOLLOW)
    except OSError:  # absent, a link, unreadable: not a manifest of ours
        return None
    with os.fdopen(handle, "rb") as stream:
        data = stream.read(65536)
    try:
        manifest = json.loads(data)
    except ValueError:
        return None
    return manifest if isinstance(manifest, dict) and isinstance(manifest.get("kind"), str) else None


def write_manifest(folder: str | Path, kind: str) -> None:
    """Marks ``folder`` (which exists) as holding ``kind`` output; an existing manifest is kept."""
    from aarmvs import __version__

    folder = Path(folder)
    if read_manifest(folder) is not None:
        return
    path = folder / MANIFEST_NAME
    record = json.dumps({"format": _FORMAT, "kind": kind, "written_by": f"aarmvs {__version__}"}) + "\n"
    handle = open_no_follow(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
    with os.fdopen(handle, "w") as stream:
        stream.write(record)


# Output-path checks ------------------------------------------------------------------------------------
def _resolved(path: str | Path) -> Path:
    return Path(os.path.realpath(os.path.abspath(path)))


def _is_within(path: Path, folder: Path) -> bool:
    return path == folder or folder in path.parents


def check_not_an_input(output: str | Path, inputs: Iterable[str | Path]) -> None:
    """Refuses an output path that is one of ``inputs`` or a folder above one."""
    target = _resolved(output)
    for given in inputs:
        if given is None:
            continue
        source = _resolved(given)
        if target == source:
            raise file_error(output, f"is an input of this command ({given}); choose another output path")
        if _is_within(source, target):
            raise file_error(output, f"holds an input of this command ({given}); choose an output folder "
                             "that does not contain the input")


def check_output_file(path: str | Path, inputs: Iterable[str | Path] = ()) -> None:
    """Refuses (one line) an output file path that is a folder, lies under a file, or is one of ``inputs``."""
    path = Path(path)
    if path.is_dir():
        raise file_error(path, "is a folder; give the path of the file to write")
    check_not_an_input(path, inputs)
    _check_parents(path)


def _check_parents(path: Path) -> None:
    """Refuses a path under a file (its nearest existing parent must be a folder)."""
    for parent in path.absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise file_error(parent, "is a file, where a folder is needed")
            return


def foreign_entries(folder: Path) -> list[str]:
    """The entries of ``folder`` that are not the tool's bookkeeping (sorted names)."""
    return sorted(name for name in os.listdir(folder) if name not in BOOKKEEPING)


def check_output_folder(folder: str | Path, kind: str, inputs: Iterable[str | Path] = (),
                        overwrite: bool = False, replaced_whole: bool = False) -> None:
    """Refuses (one line) an output folder that is not the tool's: a file, an input or a folder above one,
    or a folder with other content than ``kind`` output. Writes nothing.

    ``replaced_whole``: the command swaps the folder as a whole (import, synth, export), so a finished
    output of its kind is replaced only with ``overwrite``.
    """
    folder = Path(folder)
    if folder.is_symlink() and not folder.exists():
        raise file_error(folder, "is a broken symbolic link")
    if folder.exists() and not folder.is_dir():
        raise file_error(folder, "the output path is a file, not a folder")
    check_not_an_input(folder, inputs)
    _check_parents(folder)
    if not folder.is_dir():
        return
    entries = foreign_entries(folder)
    if not entries:
        return
    manifest = read_manifest(folder)
    accepted = COMPATIBLE_KINDS.get(kind, {kind})
    if manifest is None or manifest["kind"] not in accepted:
        what = "no aarmvs output" if manifest is None else f"aarmvs {manifest['kind']} output, not {kind} output"
        shown = ", ".join(entries[:3]) + (", ..." if len(entries) > 3 else "")
        raise file_error(folder, f"holds {what} ({shown}); aarmvs writes only into a new folder, an empty one "
                         f"or its own {kind} output, so choose another folder")
    if replaced_whole and not overwrite:
        raise file_error(folder, f"holds a finished {kind} output; pass --overwrite to replace it")


# The temporaries journal ---------------------------------------------------------------------------------
def _owning_folder(path: Path) -> Path | None:
    """The nearest folder at or above ``path``'s parent (up to :data:`_LEVELS`) that has a manifest."""
    folder = path.parent
    for _ in range(_LEVELS):
        candidate = folder / MANIFEST_NAME
        if os.path.isfile(candidate) and not os.path.islink(candidate):
            return folder
        if folder.parent == folder:
            return None
        folder = folder.parent
    return None


def record_temporary(path: str | Path) -> None:
    """Notes ``path`` (a temporary about to be filled) in the journal of the output folder it is in, if any."""
    path = Path(os.path.abspath(path))
    owner = _owning_folder(path)
    if owner is None:
        return
    line = (os.path.relpath(path, owner) + "\n").encode()
    handle = open_no_follow(owner / JOURNAL_NAME, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o666)
    try:
        os.write(handle, line)  # one short write with O_APPEND: lines of parallel workers never interleave
    finally:
        os.close(handle)


def recorded_temporaries(folder: str | Path) -> list[Path]:
    """The temporaries recorded in ``folder``'s journal that still exist (inside the folder, not through links)."""
    from aarmvs.io.atomic import is_temporary

    folder = Path(folder)
    try:
        handle = open_no_follow(folder / JOURNAL_NAME, os.O_RDONLY)
    except FileNotFoundError:
        return []
    with os.fdopen(handle, "rb") as stream:
        lines = stream.read().decode("utf-8", "replace").splitlines()
    found = []
    for line in dict.fromkeys(lines):
        relative = Path(line)
        if not line or relative.is_absolute() or ".." in relative.parts or not is_temporary(relative):
            continue
        path = folder / relative
        parent = path.parent
        if any((folder / Path(*relative.parts[:k])).is_symlink() for k in range(1, len(relative.parts))):
            continue  # never follow a link planted on the way
        if parent.is_dir() and (path.exists() or path.is_symlink()):
            found.append(path)
    return found


def remove_recorded_temporaries(folder: str | Path) -> list[Path]:
    """Removes the recorded temporaries of earlier (killed) runs in ``folder`` and empties its journal;
    returns them. Call it only while holding the folder's lock (:func:`aarmvs.io.lock.output_lock`)."""
    folder = Path(folder)
    removed = []
    for path in recorded_temporaries(folder):
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        else:
            path.unlink()
        removed.append(path)
    journal = folder / JOURNAL_NAME
    if journal.is_symlink():
        refuse_symlink(journal)
    if journal.exists():
        journal.unlink()
    return removed
