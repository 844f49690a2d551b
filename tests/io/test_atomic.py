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
