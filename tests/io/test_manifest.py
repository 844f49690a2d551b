"""Output folders are the tool's or refused; temporaries are removed only when recorded, never by name;
the manifest, the journal, the lock and the log are never written through a symlink."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from aarmvs.errors import AarmvsError
from aarmvs.io.atomic import atomic_folder, atomic_path
from aarmvs.io.lock import LOCK_NAME, output_lock
from aarmvs.io.manifest import (JOURNAL_NAME, MANIFEST_NAME, check_output_file, check_output_folder, read_manifest,
                                recorded_temporaries, remove_recorded_temporaries, write_manifest)
from aarmvs.progress import log_file, note, open_log_files

#: Names a user may give their own files that look like aarmvs temporaries.
LOOKALIKES = ("project/.photos.old-2024_jan/IMG_0001.jpg", ".notes.20241231.tmp.txt", "depth/.00000002.k3j_x9ab.tmp.pfm")


def test_an_output_folder_is_new_empty_or_the_tools_own(tmp_path: Path) -> None:
    check_output_folder(tmp_path / "new" / "out", "reconstruction")  # not there yet
    empty = tmp_path / "empty"
    empty.mkdir()
    check_output_folder(empty, "reconstruction")
    (empty / LOCK_NAME).write_text("{}")  # a killed run's lock makes no folder foreign
    check_output_folder(empty, "reconstruction")
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.pdf").write_text("years of work")
    with pytest.raises(AarmvsError, match=r"mine: holds no aarmvs output \(thesis.pdf\); aarmvs writes only into"):
        check_output_folder(mine, "reconstruction")
    write_manifest(mine, "scene")
    assert read_manifest(mine)["kind"] == "scene"
    with pytest.raises(AarmvsError, match="holds aarmvs scene output, not reconstruction output"):
        check_output_folder(mine, "reconstruction")
    check_output_folder(mine, "scene", overwrite=True, replaced_whole=True)
    with pytest.raises(AarmvsError, match="holds a finished scene output; pass --overwrite"):
        check_output_folder(mine, "scene", replaced_whole=True)
    (tmp_path / "file").write_text("x")
    with pytest.raises(AarmvsError, match="the output path is a file"):
        check_output_folder(tmp_path / "file", "scene")
    with pytest.raises(AarmvsError, match="is a file, where a folder is needed"):
        check_output_folder(tmp_path / "file" / "out", "scene")


def test_an_output_is_never_an_input_or_a_folder_above_one(tmp_path: Path) -> None:
    scene = tmp_path / "project" / "scene"
    scene.mkdir(parents=True)
    for output in (scene, tmp_path / "project", tmp_path, Path(os.path.relpath(tmp_path / "project"))):
        with pytest.raises(AarmvsError, match="input of this command"):
            check_output_folder(output, "scene", inputs=[scene], overwrite=True, replaced_whole=True)
    check_output_folder(tmp_path / "project" / "other", "scene", inputs=[scene])
    (scene / "fused.ply").write_text("ply")
    with pytest.raises(AarmvsError, match="is an input of this command"):
        check_output_file(scene / "fused.ply", inputs=[scene / "fused.ply"])
    with pytest.raises(AarmvsError, match="is a folder"):
        check_output_file(scene, inputs=[])


_NEVER_LEFT: list = []


def _leave_open(manager):
    """Enters a context manager and never leaves it (kept referenced, so that no cleanup runs): what a run
    killed inside it leaves on disk."""
    _NEVER_LEFT.append(manager)
    return manager.__enter__()


def test_only_recorded_temporaries_are_removed(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    write_manifest(out, "reconstruction")
    for name in LOOKALIKES:
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_text("the user's")
    half_file = _leave_open(atomic_path(out / "depth" / "00000003.pfm"))
    half_file.write_bytes(b"half")
    half_folder = _leave_open(atomic_folder(out / "previous" / "abc"))
    (half_folder / "depth").mkdir()
    assert sorted(recorded_temporaries(out)) == sorted([half_file, half_folder])
    with output_lock(out, "reconstruct"):  # taking the lock removes them
        assert not half_file.exists() and not half_folder.exists()
        assert all((out / name).read_text() == "the user's" for name in LOOKALIKES)
        assert not (out / JOURNAL_NAME).exists()
    assert all((out / name).read_text() == "the user's" for name in LOOKALIKES)


def test_a_folder_without_a_manifest_records_nothing(tmp_path: Path) -> None:
    with atomic_path(tmp_path / "a.txt") as temporary:
        temporary.write_text("x")
    assert not (tmp_path / JOURNAL_NAME).exists()
    assert remove_recorded_temporaries(tmp_path) == []


def test_a_journal_line_never_reaches_outside_the_folder(tmp_path: Path) -> None:
    out, victim = tmp_path / "out", tmp_path / ".victim.abcdefgh.tmp.txt"
    out.mkdir()
    write_manifest(out, "reconstruction")
    victim.write_text("keep")
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "elsewhere" / ".x.abcdefgh.tmp.txt").write_text("keep")
    os.symlink(tmp_path / "elsewhere", out / "linked")
    (out / JOURNAL_NAME).write_text(f"../{victim.name}\n{victim}\nlinked/.x.abcdefgh.tmp.txt\n")
    assert remove_recorded_temporaries(out) == []
    assert victim.read_text() == "keep" and (tmp_path / "elsewhere" / ".x.abcdefgh.tmp.txt").read_text() == "keep"


@pytest.mark.parametrize("name", [LOCK_NAME, JOURNAL_NAME])
def test_symlinks_at_the_tools_own_names_are_refused(tmp_path: Path, name: str) -> None:
    out, target = tmp_path / "out", tmp_path / "victim.txt"
    out.mkdir()
    write_manifest(out, "reconstruction")
    target.write_text("precious\n")
    os.symlink(target, out / name)
    with pytest.raises(AarmvsError, match=f"{name}: is a symbolic link"):
        with output_lock(out, "reconstruct"):
            pass
    assert target.read_text() == "precious\n"


def test_a_symlinked_manifest_is_not_a_manifest(tmp_path: Path) -> None:
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    write_manifest(elsewhere, "reconstruction")
    out = tmp_path / "out"
    out.mkdir()
    (out / "thesis.pdf").write_text("x")
    os.symlink(elsewhere / MANIFEST_NAME, out / MANIFEST_NAME)
    assert read_manifest(out) is None
    with pytest.raises(AarmvsError, match="holds no aarmvs output"):
        check_output_folder(out, "reconstruction")


def test_a_deferred_log_is_written_only_once_opened_and_never_through_a_link(tmp_path: Path) -> None:
    log = tmp_path / "log.txt"
    with log_file(log, deferred=True):
        note("checked")
    assert not log.exists()  # a run that failed its checks leaves no log
    with log_file(log, deferred=True):
        note("checked")
        open_log_files()
        note("computed")
    assert log.read_text().splitlines()[1:] == ["checked", "computed"]
    target = tmp_path / "victim.txt"
    target.write_text("precious\n")
    log.unlink()
    os.symlink(target, log)
    with pytest.raises(AarmvsError, match="log.txt: is a symbolic link"):
        with log_file(log):
            pass
    assert target.read_text() == "precious\n"
