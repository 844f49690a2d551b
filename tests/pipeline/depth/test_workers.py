"""Depth maps in worker processes: core count, identical outputs, one progress bar, errors, Ctrl-C, resume."""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch

from aarmvs.cli import main
from aarmvs.errors import AarmvsError
from aarmvs.pipeline.depth.predict import DepthOptions, run_depth
from aarmvs.pipeline.depth.workers import (
    Schedule,
    cgroup_cpu_limit,
    choose_task,
    physical_cores,
    resolved_workers,
    torch_threads,
)
from tests.support import SHARED, run_aarmvs_here

WEIGHTS = SHARED / "weights" / "model_dtu_v2.ckpt"
BIN = Path(sys.executable).parent
VIEWS = 6
FLAGS = ["--weights", str(WEIGHTS), "--max-size", "96x72", "--num-views", "3", "--num-depths", "16",
         "--interval-scale", "8", "--device", "cpu"]
OUTPUT_FOLDERS = ("depth", "confidence", "depth_png", "confidence_png", "cams", "images")


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    if not WEIGHTS.exists():
        pytest.skip("needs ../shared/weights/model_dtu_v2.ckpt")
    from aarmvs.synthetic.scene import generate_scene

    return generate_scene(tmp_path_factory.mktemp("workers") / "scene", views=VIEWS, size=(96, 72), seed=3)


def _options(**changes) -> DepthOptions:
    return DepthOptions.from_values({**dict(weights=str(WEIGHTS), num_views=3, num_depths=16, interval_scale=8.0,
                                  max_size=(96, 72), device="cpu"), **changes})


def _children(pid: int) -> list[int]:
    """Live (not zombie) child processes of ``pid``."""
    children = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            children.append(int(stat.parent.name))
    return children


def _leftovers(out: Path) -> list[Path]:
    return [path for path in out.rglob("*") if ".tmp" in path.name]


def test_physical_cores_counts_each_core_of_the_affinity_set_once() -> None:
    listing = shutil.which("lscpu")
    if listing is None:
        pytest.skip("needs lscpu to cross-check")
    rows = subprocess.run([listing, "-p=CPU,CORE,SOCKET"], capture_output=True, text=True, check=True).stdout
    allowed = os.sched_getaffinity(0)
    cores = {tuple(row.split(",")[1:]) for row in rows.splitlines()
             if row and not row.startswith("#") and int(row.split(",")[0]) in allowed}
    assert physical_cores() == min(len(cores), cgroup_cpu_limit() or len(cores))


def test_cgroup_quota_rounds_up_and_max_means_none(tmp_path: Path) -> None:
    quota = tmp_path / "cpu.max"
    quota.write_text("150000 100000\n")
    assert cgroup_cpu_limit(quota) == 2
    quota.write_text("max 100000\n")
    assert cgroup_cpu_limit(quota) is None
    assert cgroup_cpu_limit(tmp_path / "absent") is None


def test_resolved_workers(monkeypatch) -> None:
    monkeypatch.delenv("LOCAL_WORLD_SIZE", raising=False)
    cpu, cuda = torch.device("cpu"), torch.device("cuda")
    assert resolved_workers(_options(), cpu) == physical_cores()
    assert resolved_workers(_options(workers=3), cpu) == 3
    monkeypatch.setenv("LOCAL_WORLD_SIZE", str(2 * physical_cores()))  # more ranks than cores: one worker each
    assert resolved_workers(_options(), cpu) == 1
    assert resolved_workers(_options(), cuda) == 1 and resolved_workers(_options(workers=1), cuda) == 1
    with pytest.raises(AarmvsError, match="torchrun"):
        resolved_workers(_options(workers=2), cuda)
    for bad in (0, -1, "many", 1.5):
        with pytest.raises(AarmvsError, match="--workers"):
            _options(workers=bad).validate()


def test_workers_flag(capsys) -> None:
    from aarmvs.cli import build_parser
    from aarmvs.cli.reconstruct import options_from_args

    assert build_parser().parse_args(["depth", "S", "-o", "O"]).workers == "auto"
    assert build_parser().parse_args(["depth", "S", "-o", "O", "--workers", "3"]).workers == 3
    assert options_from_args(build_parser().parse_args(["reconstruct", "S", "-o", "O", "--workers", "1"])).depth.workers == 1
    assert options_from_args(build_parser().parse_args(["reconstruct", "S", "-o", "O"])).depth.workers == "auto"
    with pytest.raises(SystemExit):
        build_parser().parse_args(["depth", "S", "-o", "O", "--workers", "none"])
    assert "--workers: must be 'auto' or a positive number" in capsys.readouterr().err


def test_choose_task_prefers_shared_views_then_the_next_position() -> None:
    sets = {0: [0, 1, 2], 1: [1, 0, 2], 2: [2, 1, 3], 3: [3, 4, 2], 4: [4, 3, 5], 5: [5, 4, 6]}
    position = {ref_id: ref_id for ref_id in sets}
    assert choose_task([1, 2, 3, 4, 5], sets, recent=[0], after=0, position=position) == 1  # three shared views
    assert choose_task([1, 4, 5], sets, recent=[0], after=3, position=position) == 1  # shared views before order
    assert choose_task([1, 2, 3], sets, recent=[5], after=0, position=position) == 3  # only 3 shares a view (4)
    assert choose_task([2, 3, 5], sets, recent=[0, 1], after=1, position=position) == 2
    assert choose_task([2, 3, 4, 5], sets, recent=[], after=2, position=position) == 3  # no history: the next one
    assert choose_task([0, 1], sets, recent=[], after=4, position=position) == 0  # wrapping around


def test_schedule_starts_workers_apart_and_keeps_neighbours_together() -> None:
    """Scan-like view sets (each reference with its neighbours): each worker takes a contiguous run."""
    todo = list(range(12))
    sets = {ref_id: [ref_id, *(v for v in (ref_id - 1, ref_id + 1, ref_id - 2, ref_id + 2) if 0 <= v < 12)]
            for ref_id in todo}
    schedule = Schedule(todo, sets, workers=3)
    assert [schedule.peek(worker) for worker in range(3)] == [0, 4, 8]
    taken: dict[int, list[int]] = {0: [], 1: [], 2: []}
    while schedule.remaining:
        for worker in range(3):
            if schedule.remaining:
                taken[worker].append(schedule.take(worker))
    assert taken == {0: [0, 1, 2, 3], 1: [4, 5, 6, 7], 2: [8, 9, 10, 11]}
    # A worker that runs out takes the remaining reference nearest its last views.
    schedule = Schedule(todo, sets, workers=2)
    first = [schedule.take(0) for _ in range(6)] + [schedule.take(1)]
    assert first == [0, 1, 2, 3, 4, 5, 6] and schedule.take(0) == 7


@pytest.mark.slow
@pytest.mark.weights
@pytest.mark.parametrize(("dtype", "views"), [("fp32", [0, 2, 3, 5]), ("bf16", [0, 3])], ids=["fp32", "bf16"])
def test_two_workers_write_the_same_bytes_as_one(scene: Path, tmp_path: Path, capsys, dtype: str,
                                                 views: list[int]) -> None:
    """fp32 over four views (each worker reuses its cached features for its second view); bf16, whose
    emulated kernels are several times slower on a CPU without bf16 instructions, over one view per worker."""
    with torch_threads(1):  # one worker is one thread; more intra-op threads round the confidence differently
        one = run_depth(scene, tmp_path / "one", _options(dtype=dtype, workers=1, ref_views=views))
    capsys.readouterr()
    two = run_depth(scene, tmp_path / "two", _options(dtype=dtype, workers=2, ref_views=views))
    bar = capsys.readouterr().err
    assert (one.workers, two.workers, two.computed) == (1, 2, len(views))
    assert len(two.peak_bytes) == 2 and min(two.peak_bytes) > 0
    # one bar of all the views, with the time left
    assert bar.count("depth maps:   0%") == 1 and f"/{len(views)} [00:0" in bar and "<" in bar
    for folder in OUTPUT_FOLDERS:
        names = sorted(path.name for path in (tmp_path / "one" / folder).iterdir())
        assert len(names) == len(views) and names == sorted(path.name for path in (tmp_path / "two" / folder).iterdir())
        for name in names:
            assert (tmp_path / "one" / folder / name).read_bytes() == (tmp_path / "two" / folder / name).read_bytes()


@pytest.mark.slow
@pytest.mark.weights
def test_a_worker_error_ends_the_run_in_one_line_naming_the_view(scene: Path, tmp_path: Path, capsys) -> None:
    from aarmvs.io.manifest import write_manifest

    out = tmp_path / "out"
    (out / "depth_png" / "00000004.png").mkdir(parents=True)  # view 4's preview cannot be written
    write_manifest(out, "depth")  # a depth output of the tool's own (a foreign folder is refused before any work)
    code = main(["depth", str(scene), "-o", str(out), *FLAGS, "--workers", "2", "--quiet"])
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    assert err.startswith("aarmvs depth: error: view 4: ") and "00000004.png: cannot write (Is a directory)" in err
    assert _children(os.getpid()) == []  # every worker stopped
    assert _leftovers(out) == []


def _finished_views(out: Path) -> list[str]:
    """The views whose files are all written: the fingerprint comes last (a temporary's name is skipped)."""
    from aarmvs.io.atomic import visible_files

    return [path.stem for path in visible_files(out / "fingerprints", "*.json")]


def _start_and_wait_for_a_finished_view(command: list[str], out: Path) -> tuple[subprocess.Popen, list[int]]:
    """Starts ``command`` and returns once a view is finished, with the worker pids."""
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    # As from a terminal: a test runner started in the background (SIGINT ignored) must not pass that on.
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env,
                               preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 300
    while not _finished_views(out) and process.poll() is None and time.monotonic() < deadline:
        time.sleep(0.05)
    workers = _children(process.pid)
    assert process.poll() is None and len(workers) == 2, process.communicate()
    return process, workers


@pytest.mark.slow
@pytest.mark.weights
def test_a_killed_worker_ends_the_run_naming_its_view(scene: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    # 64 hypotheses: when the first of the six views is finished, both workers hold one for seconds more
    command = [str(BIN / "aarmvs"), "depth", str(scene), "-o", str(out), *FLAGS, "--num-depths", "64", "--workers", "2"]
    process, workers = _start_and_wait_for_a_finished_view(command, out)
    os.kill(workers[0], signal.SIGKILL)  # as the out-of-memory killer would
    _, err = process.communicate(timeout=60)
    assert process.returncode == 2
    last = err.strip().splitlines()[-1]
    assert re.fullmatch(r"aarmvs depth: error: view \d: the worker process ended unexpectedly with exit code -9 "
                        r"\(killed: out of memory\?\)", last), err
    assert not any(Path(f"/proc/{pid}").exists() for pid in workers)


@pytest.mark.slow
@pytest.mark.weights
def test_ctrl_c_stops_every_worker_keeps_finished_views_and_resumes(scene: Path, tmp_path: Path) -> None:
    """Four references for two workers: when the first view is finished, the others are in progress or
    waiting; a Ctrl-C then ends the run at once, whatever the parent and the workers are doing, and a rerun
    computes only what was not finished. At 192 hypotheses a view takes longer than the 10 s allowed."""
    out = tmp_path / "out"
    refs = 4  # one view finished, one in progress in each worker, one waiting
    arguments = ["depth", str(scene), "-o", str(out), *FLAGS, "--num-depths", "192", "--ref-views", f"0-{refs - 1}",
                 "--workers", "2"]
    command = [str(BIN / "aarmvs"), *arguments]
    process, workers = _start_and_wait_for_a_finished_view(command, out)
    process.send_signal(signal.SIGINT)
    interrupted = time.monotonic()
    printed: list[tuple[str, str]] = []  # the pipes are read meanwhile, so that no write of the run waits
    reader = threading.Thread(target=lambda: printed.append(process.communicate(timeout=60)))
    reader.start()
    process.wait(timeout=60)
    ended = time.monotonic() - interrupted  # when the process ended, not when the last pipe closed
    reader.join()
    err = printed[0][1]
    assert ended < 10, err  # promptly, not after the views in progress
    assert process.returncode == 130 and err.strip().splitlines()[-1] == "aarmvs depth: interrupted", err
    assert not any(Path(f"/proc/{pid}").exists() for pid in workers)
    assert _leftovers(out) == []
    finished = {f"{name}.pfm": (out / "depth" / f"{name}.pfm").stat().st_mtime_ns for name in _finished_views(out)}
    assert 1 <= len(finished) < refs

    again = run_aarmvs_here(*arguments, "--quiet")  # resuming is not about the process: run in this one
    assert again.returncode == 0, again.stderr
    assert f"{refs - len(finished)} computed" in again.stdout and f"{len(finished)} already finished" in again.stdout
    assert {name: (out / "depth" / name).stat().st_mtime_ns for name in finished} == finished
    assert len(list((out / "confidence").glob("*.pfm"))) == refs
