"""Operating-system and format errors through the real ``aarmvs`` command: one line naming the path and the
cause, exit 2, no traceback (``--verbose`` and ``AARMVS_TRACEBACK=1`` add it); nothing half-written. Each kind
of error runs the command as a process at least once; its further cases run ``aarmvs.cli.main`` in this
process (the same line and exit code, without an interpreter and torch start-up each)."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tests.support import one_error_line, run_aarmvs, run_aarmvs_here


def _mount_tmpfs(folder: Path, options: str) -> bool:
    """Mounts a small tmpfs on ``folder`` (root only); False when this machine does not allow it."""
    if os.geteuid() != 0:
        return False
    return subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(folder)],
                          capture_output=True).returncode == 0


@pytest.fixture
def full_disk(tmp_path: Path):
    """A folder on a 256 KiB file system (errno 28 once it is full); without root, a 256 KiB file-size
    limit (errno 27) on the command stands in for it."""
    folder = tmp_path / "full"
    folder.mkdir()
    mounted = _mount_tmpfs(folder, "size=256k")
    limit = {} if mounted else {"preexec_fn": _limit_file_size}
    yield folder, limit, "No space left on device" if mounted else "File too large"
    if mounted:
        subprocess.run(["umount", str(folder)], check=True)


def _limit_file_size() -> None:
    import resource
    import signal

    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
    resource.setrlimit(resource.RLIMIT_FSIZE, (256 * 1024, 256 * 1024))


@pytest.fixture
def read_only(tmp_path: Path):
    """A folder nobody may write to: a read-only mount for root (who ignores permissions), else mode 0555."""
    folder = tmp_path / "read-only"
    folder.mkdir()
    mounted = _mount_tmpfs(folder, "ro,size=64k")
    if not mounted:
        if os.geteuid() == 0:
            pytest.skip("root without mount(8): no way to make a read-only folder here")
        folder.chmod(0o555)
    yield folder
    if mounted:
        subprocess.run(["umount", str(folder)], check=True)
    else:
        folder.chmod(0o755)


def _input_scene(folder: Path) -> Path:
    """A generated scene (3 views, 64x48) made in this process: an input of the commands under test."""
    from aarmvs.synthetic.scene import generate_scene

    return generate_scene(folder, views=3, size=(64, 48))


@pytest.mark.slow
def test_disk_full_names_the_file(full_disk) -> None:
    folder, limit, cause = full_disk
    result = run_aarmvs("synth", str(folder / "scene"), "--views", "3", "--size", "320x256", **limit)
    line = one_error_line(result)
    assert str(folder) in line and "cannot write" in line and cause in line
    assert not (folder / "scene").exists()  # a generated scene appears whole or not at all


def test_read_only_output_folder(read_only: Path, tmp_path: Path) -> None:
    line = one_error_line(run_aarmvs("synth", str(read_only / "scene"), "--views", "3", "--size", "64x48"))
    assert str(read_only) in line and ("Read-only file system" in line or "Permission denied" in line)
    scene = _input_scene(tmp_path / "scene")
    line = one_error_line(run_aarmvs_here("depth", str(scene), "-o", str(read_only / "out"), "--weights",
                                          "missing.ckpt"))
    assert "missing.ckpt" in line  # the inputs are checked first
    line = one_error_line(run_aarmvs_here("evaluate", str(scene / "gt" / "points.ply"), "--gt", str(scene / "gt" /
                                          "points.ply"), "-o", str(read_only / "report")))
    assert str(read_only / "report") in line and ("Read-only" in line or "Permission denied" in line)


def test_output_path_that_is_a_file_or_under_one(tmp_path: Path) -> None:
    scene = _input_scene(tmp_path / "scene")
    a_file = tmp_path / "a-file"
    a_file.write_text("keep me")
    line = one_error_line(run_aarmvs("evaluate", str(scene / "gt" / "points.ply"), "--gt",
                                     str(scene / "gt" / "points.ply"), "-o", str(a_file)))
    assert f"{a_file}: the output path is a file" in line
    line = one_error_line(run_aarmvs_here("synth", str(a_file / "scene"), "--views", "3", "--size", "64x48"))
    assert f"{a_file}: is a file, where a folder is needed" in line
    assert a_file.read_text() == "keep me"


def test_idr_camera_files_that_are_no_archive(tmp_path: Path) -> None:
    from aarmvs.io.images import write_image

    src = tmp_path / "idr"
    (src / "image").mkdir(parents=True)
    for index in range(2):
        write_image(src / "image" / f"{index:03d}.png", np.zeros((8, 8, 3), np.uint8))
    cameras = src / "cameras_sphere.npz"
    cameras.write_bytes(b"PK\x03\x04 not really a zip archive")
    line = one_error_line(run_aarmvs("import", str(src), "-o", str(tmp_path / "out")))
    assert f"{cameras}: cannot read camera file" in line and "zip" in line
    with cameras.open("wb") as handle:
        np.save(handle, np.eye(4))
    line = one_error_line(run_aarmvs_here("import", str(src), "-o", str(tmp_path / "out")))
    assert f"{cameras}: cannot read camera file" in line and ".npy" in line
    assert not (tmp_path / "out").exists()


def test_weights_info_on_a_folder(tmp_path: Path) -> None:
    line = one_error_line(run_aarmvs("weights", "info", str(tmp_path)))
    assert f"{tmp_path}: a folder, but not a training checkpoint" in line


def test_verbose_and_the_environment_variable_add_the_traceback(tmp_path: Path) -> None:
    for result in (run_aarmvs("--verbose", "weights", "info", str(tmp_path)),
                   run_aarmvs("weights", "info", "--verbose", str(tmp_path)),
                   run_aarmvs("weights", "info", str(tmp_path), env_extra={"AARMVS_TRACEBACK": "1"})):
        assert result.returncode == 2 and "Traceback (most recent call last)" in result.stderr
        assert result.stderr.strip().splitlines()[-1].startswith("aarmvs weights: error:")
