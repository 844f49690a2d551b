"""Reruns that go wrong, through the real CLI: a second run into a folder in use, a failed rerun, a rerun
killed after the settings changed, a failed fusion, the temporaries a killed run leaves behind, and the
user's own files in an output folder (kept, whatever their names). The runs that are locked, stopped or
killed are processes of the ``aarmvs`` command; the others run its ``main`` in this process."""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.cli.bad_inputs import snapshot
from tests.support import SHARED, one_error_line, run_aarmvs_here

WEIGHTS = SHARED / "weights" / "model_dtu_v2.ckpt"
TINY = ["--max-size", "64x48", "--num-views", "3", "--num-depths", "8", "--interval-scale", "28", "--device", "cpu",
        "--quiet", "--weights", str(WEIGHTS), "--no-eval-plots"]  # the evaluation's plots are not what is checked

#: Each test runs the command one to four times (a process start alone costs about 4 CPU seconds here); one
#: worker runs them all, so that the finished reconstruction they copy is made once.
pytestmark = [pytest.mark.slow, pytest.mark.weights, pytest.mark.xdist_group("reliability"),
              pytest.mark.usefixtures("single_thread"),
              pytest.mark.skipif(not WEIGHTS.exists(), reason="needs ../shared/weights")]


@pytest.fixture(scope="module")
def base_scene(tmp_path_factory) -> Path:
    from aarmvs.synthetic.scene import generate_scene

    return generate_scene(tmp_path_factory.mktemp("reliability") / "scene", views=3, size=(64, 48), seed=5)


@pytest.fixture(scope="module")
def finished(base_scene: Path, tmp_path_factory) -> Path:
    """A finished reconstruction of the scene (8 depth planes)."""
    out = tmp_path_factory.mktemp("finished") / "out"
    result = run_aarmvs_here("reconstruct", str(base_scene), "-o", str(out), *TINY)
    assert result.returncode == 0, result.stderr[-3000:]
    return out


@pytest.fixture
def output(finished: Path, tmp_path: Path) -> Path:
    copy = tmp_path / "out"
    shutil.copytree(finished, copy)
    return copy


def start(*args: str) -> subprocess.Popen:
    command = [str(Path(sys.executable).with_name("aarmvs")), *args]
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "OMP_NUM_THREADS": "1"})


def wait_for(condition, process: subprocess.Popen, seconds: float = 240) -> None:
    deadline = time.monotonic() + seconds
    while not condition():
        assert process.poll() is None, process.communicate()[1][-3000:]
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.05)


def test_a_second_run_into_a_folder_in_use_stops_at_once(base_scene: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    first = start("reconstruct", str(base_scene), "-o", str(out), *TINY)
    try:
        wait_for(lambda: (out / ".aarmvs.lock").is_file() and str(first.pid) in (out / ".aarmvs.lock").read_text(),
                 first)
        first.send_signal(signal.SIGSTOP)  # holds the lock while the second run tries
        # The lock is held by another process (the stopped one); the refused run may be this one.
        second = run_aarmvs_here("reconstruct", str(base_scene), "-o", str(out), *TINY, "--num-depths", "16")
        line = one_error_line(second)
        assert f"{out}: in use by 'aarmvs reconstruct' (pid {first.pid} on host" in line
        first.send_signal(signal.SIGCONT)
        _, stderr = first.communicate(timeout=300)
        assert first.returncode == 0, stderr[-3000:]
    finally:
        if first.poll() is None:
            first.kill()
    from aarmvs.io.pfm import read_pfm
    import json

    settings = json.loads((out / "settings.json").read_text())
    assert settings["depth"]["num_depths"] == 8 and not (out / ".aarmvs.lock").exists()
    assert {f"{v:08d}.pfm" for v in range(3)} == {p.name for p in (out / "depth").iterdir()}
    assert read_pfm(out / "depth" / "00000000.pfm").shape == (48, 64)


def test_a_failed_rerun_deletes_nothing(base_scene: Path, output: Path, tmp_path: Path) -> None:
    before = snapshot(output)
    for bad in (["--weights", str(tmp_path / "missing.ckpt")], ["--num-depths", "16", "--weights", str(tmp_path)]):
        for command in ("depth", "reconstruct"):
            one_error_line(run_aarmvs_here(command, str(base_scene), "-o", str(output), *TINY, *bad))
            assert snapshot(output) == before, (command, bad)


def test_changed_settings_keep_the_old_results_until_the_new_ones_are_done(base_scene: Path, output: Path) -> None:
    import json

    # pair.txt, the HTML report, the log and the manifest of the folder are not results of one depth setting:
    # they stay in place.
    before = {name: digest for name, digest in snapshot(output).items()
              if name not in ("pair.txt", "index.html", "log.txt", ".aarmvs-output.json")}
    old_key = hashlib.sha256(json.dumps(json.loads((output / "settings.json").read_text())["depth"],
                                        sort_keys=True).encode()).hexdigest()[:12]
    kept = output / "previous" / old_key
    changed = start("reconstruct", str(base_scene), "-o", str(output), *TINY, "--num-depths", "16")
    try:
        wait_for(lambda: (kept / "depth").is_dir(), changed)
        changed.send_signal(signal.SIGKILL)  # killed mid-run, with the new settings in place
        changed.wait(timeout=60)
    finally:
        if changed.poll() is None:
            changed.kill()
    assert {k.removeprefix(f"previous/{old_key}/"): v for k, v in snapshot(output).items()
            if k.startswith(f"previous/{old_key}/")} == before  # every old result, moved aside intact
    # The old settings again: their results come back as they were, nothing is recomputed.
    again = run_aarmvs_here("reconstruct", str(base_scene), "-o", str(output), *TINY)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "3 resumed" in again.stdout and not (output / "previous").exists()
    after = snapshot(output)
    for name, digest in before.items():
        if name.startswith(("depth/", "confidence/", "cams/", "images/")):
            assert after[name] == digest, name


def test_a_failed_fusion_keeps_the_last_cloud_and_its_summary(base_scene: Path, output: Path) -> None:
    cloud, summary = (output / "fused.ply").read_bytes(), (output / "summary.json").read_bytes()
    line = one_error_line(run_aarmvs_here("reconstruct", str(base_scene), "-o", str(output), *TINY, "--confidence", "1"))
    assert "no points survived filtering" in line  # found by the fusion itself, after the depth stage
    assert (output / "fused.ply").read_bytes() == cloud and (output / "summary.json").read_bytes() == summary


def test_temporaries_of_a_killed_run_do_not_break_later_runs(base_scene: Path, output: Path) -> None:
    depth = output / "depth"

    def plant() -> list[Path]:
        """What a SIGKILL between writing and renaming leaves: hidden temporaries beside the real files,
        recorded in the folder's journal as atomic_path records them."""
        from aarmvs.io.manifest import record_temporary

        strays = [depth / ".00000002.x8k2_q7m.tmp.pfm", output / ".fused.ab12cd34.tmp.ply"]
        shutil.copy(depth / "00000002.pfm", strays[0])
        shutil.copy(output / "fused.ply", strays[1])
        for stray in strays:
            record_temporary(stray)
        return strays

    strays = plant()
    report = output.parent / "report"
    evaluated = run_aarmvs_here("evaluate", str(output), "--gt", str(base_scene), "-o", str(report), "--no-plots")
    assert evaluated.returncode == 0, evaluated.stderr[-3000:]
    assert (report / "report.json").is_file() and all(stray.exists() for stray in strays)
    again = run_aarmvs_here("reconstruct", str(base_scene), "-o", str(output), *TINY)
    assert again.returncode == 0, again.stderr[-3000:]
    assert "precision" in again.stdout and not any(stray.exists() for stray in strays)


def test_the_users_files_in_an_output_survive_reruns_and_evaluations(base_scene: Path, output: Path) -> None:
    # Names like those of temporaries, but never recorded in the folder's journal: never removed.
    mine = [output / "project" / ".photos.old-2024_jan" / "IMG_0001.jpg", output / ".notes.20241231.tmp.txt"]
    for path in mine:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("the user's\n")
    again = run_aarmvs_here("reconstruct", str(base_scene), "-o", str(output), *TINY)
    assert again.returncode == 0 and "3 resumed" in again.stdout, again.stderr[-3000:]
    evaluated = run_aarmvs_here("evaluate", str(output), "--gt", str(base_scene), "-o", str(output / "evaluation"),
                           "--no-plots")
    assert evaluated.returncode == 0, evaluated.stderr[-3000:]
    assert all(path.read_text() == "the user's\n" for path in mine)
    assert not (output / ".aarmvs-temporaries").exists() and not (output / "evaluation" / ".aarmvs-temporaries").exists()
