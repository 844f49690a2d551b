"""Atomic writes: the final name appears only on success, with the umask's permissions."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from aarmvs.io.atomic import atomic_path, atomic_write_text


def test_success_renames_and_follows_umask(tmp_path: Path) -> None:
    target = tmp_path / "sub" / "out.txt"
    old = os.umask(0o022)
    try:
        atomic_write_text(target, "hello")
    finally:
        os.umask(old)
    assert target.read_text() == "hello"
    assert stat.S_IMODE(target.stat().st_mode) == 0o644
    assert [p.name for p in target.parent.iterdir()] == ["out.txt"]


def test_failure_leaves_nothing_behind(tmp_path: Path) -> None:
    target = tmp_path / "out.pfm"
    with pytest.raises(RuntimeError):
        with atomic_path(target) as temporary:
            assert temporary.suffix == ".pfm"
            temporary.write_bytes(b"partial")
            raise RuntimeError("killed midway")
    assert list(tmp_path.iterdir()) == []


def test_errors_inside_a_staging_folder_name_where_the_file_was_to_end_up(tmp_path: Path) -> None:
    """A write that fails in the hidden staging folder (a full disk) is reported under the user's folder."""
    import errno

    from aarmvs.errors import AarmvsError
    from aarmvs.io.atomic import atomic_folder

    target = tmp_path / "workspace"
    with pytest.raises(AarmvsError) as caught:
        with atomic_folder(target) as staging:
            (staging / "stereo").mkdir()
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(staging / "stereo" / "a.bin"))
    assert str(caught.value) == f"{target / 'stereo' / 'a.bin'}: cannot write (No space left on device)"
    with pytest.raises(AarmvsError) as caught:
        with atomic_folder(target) as staging:
            atomic_write_text(staging / "notes.txt", "x")
            with atomic_path(staging / "sub" / "b.txt") as temporary:  # a file's own writer fails
                raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(temporary))
    assert str(caught.value).startswith(f"{target / 'sub' / 'b.txt'}: cannot write")
    assert sorted(p.name for p in tmp_path.iterdir()) == []  # no staging folder left, nothing created
