"""Helpers every benchmark shares: argument types, timers, peak memory and the machine line.

A benchmark imports it as a sibling (``from common import ...``), which works when the script is run as
``python benchmarks/bench_x.py`` (its folder is first on ``sys.path``). Light: no torch or numpy here,
so ``--help`` stays fast. ``tests/benchmarks/test_benchmarks.py`` runs every benchmark's ``--help``.
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import resource
import time
from collections.abc import Callable
from pathlib import Path

#: The instruction-set features that decide this project's CPU speed (numba's vector width, bf16 matmuls).
ISA_FLAGS = ("avx2", "avx512f", "avx512_bf16", "amx_bf16")


def parse_size(text: str) -> tuple[int, int]:
    """``WxH`` (e.g. ``320x240``) as ``(width, height)``; an argparse type."""
    match = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not match or min(int(match[1]), int(match[2])) < 1:
        raise argparse.ArgumentTypeError(f"expected a positive WIDTHxHEIGHT, got {text!r}")
    return int(match[1]), int(match[2])


def parse_ids(text: str) -> list[int]:
    """``0,24`` or ``0-5,10`` as a list of ids; an argparse type."""
    ids: list[int] = []
    for part in filter(None, (piece.strip() for piece in text.split(","))):
        match = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not match:
            raise argparse.ArgumentTypeError(f"expected ids like 0,24 or 0-5, got {text!r}")
        first = int(match[1])
        ids.extend(range(first, int(match[2] or first) + 1))
    return ids


def best_time(function: Callable[[], object], repeats: int, clock: Callable[[], float] = time.perf_counter) -> float:
    """The shortest of ``repeats`` calls of ``function``, in seconds of ``clock``."""
    times = []
    for _ in range(max(1, repeats)):
        start = clock()
        function()
        times.append(clock() - start)
    return min(times)


class Stopwatch:
    """Wall-clock and process CPU seconds (all threads) of a ``with`` block; the CPU time depends less on
    what else runs on the machine."""

    def __enter__(self) -> "Stopwatch":
        self.wall, self.cpu = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc) -> None:
        self.wall, self.cpu = time.perf_counter() - self.wall, time.process_time() - self.cpu

    def __str__(self) -> str:
        return f"{self.wall:.2f} s wall, {self.cpu:.2f} s CPU"


def peak_rss_bytes() -> int:
    """This process's peak resident set so far (``ru_maxrss``, kilobytes on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


def current_rss_bytes() -> int:
    """This process's resident set now (``/proc/self/statm``; the peak where that is missing)."""
    try:
        with open("/proc/self/statm") as statm:
            return int(statm.read().split()[1]) * resource.getpagesize()
    except OSError:
        return peak_rss_bytes()


def cpu_model(cpuinfo: Path = Path("/proc/cpuinfo")) -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what ``platform`` says."""
    try:
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def isa_features(cpuinfo: Path = Path("/proc/cpuinfo")) -> list[str]:
    """Which of :data:`ISA_FLAGS` the CPU has (empty where ``/proc/cpuinfo`` is missing)."""
    try:
        flags = next((line.split(":", 1)[1].split() for line in cpuinfo.read_text().splitlines()
                      if line.startswith("flags")), [])
    except OSError:
        return []
    return [flag for flag in ISA_FLAGS if flag in flags]


def machine_line(threads: int | None = None) -> str:
    """One line to print beside every figure: CPU model, ISA features, cores, torch threads."""
    features = "+".join(isa_features()) or "no AVX2"
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    line = f"{cpu_model()} ({features}), {cores} cores"
    return line + (f", {threads} torch threads" if threads is not None else "")


#: The environment variables that limit the instruction sets torch, oneDNN and numba use.
ISA_LIMITS = ("ATEN_CPU_CAPABILITY", "ONEDNN_MAX_CPU_ISA", "NUMBA_CPU_NAME", "NUMBA_CPU_FEATURES")


def cpu_description() -> str:
    """:func:`machine_line`, torch's dispatch capability and the ISA limits in force."""
    import torch

    limits = [f"{name}={os.environ[name]}" for name in ISA_LIMITS if os.environ.get(name)]
    return (f"cpu {machine_line()}, torch {torch.__version__} capability {torch.backends.cpu.get_cpu_capability()}, "
            f"ISA limits: {', '.join(limits) or 'none (native)'}")
