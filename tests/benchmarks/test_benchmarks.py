"""Every benchmark's ``--help``, and the cheap ones at a tiny size, run in this process as scripts (as
``python benchmarks/bench_x.py`` runs them), so that a change of the package's API breaks a test here
rather than a benchmark that nobody runs; and the shared helpers of ``benchmarks/common.py``."""

from __future__ import annotations

import argparse
import runpy
import sys
from pathlib import Path

import pytest

from tests.support import ROOT

BENCHMARKS = ROOT / "benchmarks"
SCRIPTS = sorted(path.name for path in BENCHMARKS.glob("bench_*.py"))

#: Benchmarks cheap enough to run for real at a tiny size (seconds), with the arguments that make them tiny.
TINY_RUNS = {
    "bench_evaluation.py": ["--points", "2000"],
    "bench_png16.py": ["--size", "64", "--repeat", "1"],
    "bench_fusion.py": ["--views", "3", "--size", "64x48"],
    "bench_scaling.py": ["--skip-depth", "--view-counts", "2", "3", "--fusion-size", "64x48"],
}
# The network's benchmarks (bench_gpu, bench_training, bench_inference, ...) take a minute or more even at a
# tiny size here (compiling kernels, building the network): their --help runs.


def run_script(name: str, args: list[str], monkeypatch) -> None:
    """``python benchmarks/<name> <args>`` in this process: the benchmarks folder first on ``sys.path``."""
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    monkeypatch.setattr(sys, "argv", [str(BENCHMARKS / name), *args])
    try:
        runpy.run_path(str(BENCHMARKS / name), run_name="__main__")
    except SystemExit as done:
        assert done.code in (0, None), f"{name} {' '.join(args)} exited with {done.code}"


def test_every_benchmark_is_listed_or_help_only() -> None:
    assert set(TINY_RUNS) <= set(SCRIPTS) and len(SCRIPTS) >= 13


@pytest.mark.parametrize("name", SCRIPTS)
def test_help(name: str, monkeypatch, capsys) -> None:
    run_script(name, ["--help"], monkeypatch)
    assert capsys.readouterr().out.startswith("usage: ")


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(TINY_RUNS))
def test_tiny_run(name: str, monkeypatch, tmp_path: Path, capsys) -> None:
    monkeypatch.chdir(tmp_path)  # whatever a benchmark writes by default lands here
    run_script(name, TINY_RUNS[name], monkeypatch)
    assert capsys.readouterr().out.strip()


def test_common_helpers(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.syspath_prepend(str(BENCHMARKS))
    import common

    assert common.parse_size("320x240") == (320, 240) and common.parse_size(" 8X6 ") == (8, 6)
    for bad in ("320", "0x240", "axb", "320x240x3"):
        with pytest.raises(argparse.ArgumentTypeError):
            common.parse_size(bad)
    assert common.parse_ids("0-2,10") == [0, 1, 2, 10] and common.parse_ids("24") == [24]
    with pytest.raises(argparse.ArgumentTypeError):
        common.parse_ids("1-x")
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nmodel name\t: AMD EPYC 7551\nflags\t\t: fpu sse avx2 fma\n")
    assert common.cpu_model(cpuinfo) == "AMD EPYC 7551"
    assert common.isa_features(cpuinfo) == ["avx2"]
    assert common.isa_features(tmp_path / "missing") == []
    assert common.cpu_model() in common.machine_line(2) and common.machine_line(2).endswith("2 torch threads")
    assert common.peak_rss_bytes() > 0 and common.current_rss_bytes() > 0
    calls = []
    assert common.best_time(lambda: calls.append(1), 3) >= 0 and len(calls) == 3
    with common.Stopwatch() as watch:
        sum(range(1000))
    assert watch.wall >= 0 and "s wall" in str(watch)
