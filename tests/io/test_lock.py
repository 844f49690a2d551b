"""The output-folder lock: a live owner stops a second run at once (naming it), a killed owner's lock is
taken over, a lock from another host is left to the user; the recorded temporaries of a killed run go when
the lock is taken, files that merely look like temporaries stay."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from aarmvs.errors import AarmvsError
from aarmvs.io.atomic import atomic_path, is_temporary, visible_files
from aarmvs.io.lock import LOCK_NAME, output_lock
from aarmvs.io.manifest import record_temporary, write_manifest
from tests.support import ROOT

HOLDER = """
import sys
from aarmvs.io.lock import output_lock
with output_lock(sys.argv[1], "holder"):
    print("locked", flush=True)
    sys.stdin.readline()
"""


@pytest.fixture
def holder(tmp_path: Path):
    """Another process holding the lock of ``tmp_path / 'out'`` until its stdin closes."""
    env = {**os.environ, "PYTHONPATH": f"{ROOT / 'src'}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    process = subprocess.Popen([sys.executable, "-c", HOLDER, str(tmp_path / "out")], stdin=subprocess.PIPE,
                               stdout=subprocess.PIPE, text=True, env=env)
    assert process.stdout.readline().strip() == "locked"
    yield process
    if process.poll() is None:
        process.kill()
    process.wait()


def test_a_live_owner_stops_a_second_run_naming_it(tmp_path: Path, holder) -> None:
    with pytest.raises(AarmvsError, match=rf"in use by 'aarmvs holder' \(pid {holder.pid} on host "):
        with output_lock(tmp_path / "out", "depth"):
            pass
    holder.stdin.close()  # the owner finishes: its lock file goes with it
    assert holder.wait(timeout=30) == 0
    assert not (tmp_path / "out" / LOCK_NAME).exists()
    with output_lock(tmp_path / "out", "depth") as folder:
        owner = json.loads((folder / LOCK_NAME).read_text())
        assert owner["pid"] == os.getpid() and owner["command"] == "depth"
    assert not (tmp_path / "out" / LOCK_NAME).exists()


def test_a_killed_owners_lock_is_taken_over_and_its_temporaries_removed(tmp_path: Path, holder, capsys) -> None:
    out = tmp_path / "out"
    finished = out / "depth" / "00000001.pfm"
    finished.parent.mkdir(parents=True)
    finished.write_bytes(b"finished work")
    write_manifest(out, "reconstruction")
    # What a kill between writing and renaming leaves behind, named and recorded as atomic_path and
    # atomic_folder do it.
    stray_file = out / "depth" / ".00000002.k3j_x9ab.tmp.pfm"
    stray_folder = out / "checkpoints" / ".epoch_002.tmp-a8b2c4d6"
    stray_file.write_bytes(b"half")
    stray_folder.mkdir(parents=True)
    (stray_folder / "model.safetensors").write_bytes(b"half")
    for stray in (stray_file, stray_folder):
        record_temporary(stray)
    # The user's own files, some with names like those of temporaries: never recorded, never removed.
    not_ours = [out / ".notes.tmp", out / ".cache.old-x", out / ".notes.20241231.tmp.txt",
                out / "project" / ".photos.old-2024_jan" / "IMG_0001.jpg"]
    for path in not_ours:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("mine")
    assert is_temporary(stray_file) and is_temporary(stray_folder) and is_temporary(not_ours[2])
    holder.send_signal(signal.SIGKILL)
    holder.wait(timeout=30)
    assert (out / LOCK_NAME).exists()  # a kill leaves the file: the kernel lock is what tells it is stale
    with output_lock(out, "reconstruct"):
        assert not stray_file.exists() and not stray_folder.exists()
        assert finished.read_bytes() == b"finished work" and all(path.read_text() == "mine" for path in not_ours)
    assert f"taking over the stale lock of 'aarmvs holder' (pid {holder.pid}" in capsys.readouterr().err


def test_a_lock_left_by_another_host_is_not_taken(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    other = {"pid": 4242, "host": f"not-{socket.gethostname()}", "command": "train", "started": "2026-01-01T00:00:00"}
    (out / LOCK_NAME).write_text(json.dumps(other))
    with pytest.raises(AarmvsError, match=rf"{LOCK_NAME}: left by 'aarmvs train' \(pid 4242 on host not-.*remove this"):
        with output_lock(out, "depth"):
            pass
    assert json.loads((out / LOCK_NAME).read_text()) == other


def test_a_failed_run_leaves_no_new_folder(tmp_path: Path) -> None:
    with pytest.raises(AarmvsError):
        with output_lock(tmp_path / "fresh", "depth"):
            raise AarmvsError("bad input")
    assert not (tmp_path / "fresh").exists()
    (tmp_path / "file").write_text("x")
    with pytest.raises(AarmvsError, match="is a file"):
        with output_lock(tmp_path / "file", "depth"):
            pass


def test_readers_skip_temporaries(tmp_path: Path) -> None:
    with atomic_path(tmp_path / "fused.ply") as temporary:
        temporary.write_text("ply")
        assert is_temporary(temporary) and visible_files(tmp_path, "*.ply") == []
    assert visible_files(tmp_path, "*.ply") == [tmp_path / "fused.ply"]


def test_evaluate_and_train_respect_the_lock(tmp_path: Path, holder) -> None:
    from aarmvs.synthetic.scene import generate_scene
    from tests.support import one_error_line, run_aarmvs_here

    scene = generate_scene(tmp_path / "scene", views=3, size=(32, 24), seed=2)
    points = str(scene / "gt" / "points.ply")
    out = tmp_path / "out"
    commands = (["evaluate", points, "--gt", points, "-o", str(out)],
                ["train", "--layout", "synthetic", "--root", str(tmp_path / "scenes"), "--synthetic-scenes", "1",
                 "--synthetic-views", "3", "--synthetic-size", "32", "24", "--num-views", "3", "--max-size", "32x24",
                 "--num-depths", "8", "--batch-size", "1", "--epochs", "1", "--num-workers", "0",
                 "--no-validation", "--no-progress", "--out-dir", str(out)])
    for command in commands:  # the lock is another process's (the holder); the refused commands run here
        line = one_error_line(run_aarmvs_here(*command))
        assert f"{out}: in use by 'aarmvs holder' (pid {holder.pid}" in line, command
    assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME]
