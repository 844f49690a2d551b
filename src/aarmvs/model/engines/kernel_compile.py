"""Compiles the kernels a sweep of one dtype calls, split over several processes, into numba's disk cache.

A first run compiles the ten kernels of its dtype (:mod:`.numba_kernels`); compiled one after another
that is about 12-15 CPU s here (docs/performance.md "Compile time"). :func:`compile_kernels` gives each
process a disjoint share of the kernels
(balanced by :data:`COMPILE_COST`): this process compiles its own share while helper processes
(``python -m aarmvs.model.engines.kernel_compile DTYPE NAME...``, which import numba but not torch)
compile theirs into the cache, then this process asks numba for every kernel, which loads the helpers'
work from the cache. Whatever a helper did not leave there (it failed, timed out, or the cache is not
shared) is compiled here instead, so the result never depends on the helpers.

numba writes each cache file under a temporary name and renames it, so a killed helper leaves no
half-written entry. Each kernel's index file is written by the one process that owns the kernel; the
helpers those kernels call are not cached on disk (``numba_kernels._INNER``), so no two processes write
the same index.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType

log = logging.getLogger(__name__)

#: The storage type of the engine's buffers per dtype: float32, or bfloat16 as its ``uint16`` bits.
STORAGE = {"fp32": "float32", "bf16": "uint16"}
#: CPU seconds each kernel of a dtype adds to a compile in one process (each alone in a fresh process, less the
#: 0.7 s numba takes to set up its first compile there; 2-core AMD EPYC 7551, Zen 1): the weights the shares
#: are balanced by.
COMPILE_COST = {
    "fp32": {"reweight_factor": 3.0, "lstm_update": 2.7, "group_norm_relu_into": 1.9, "gathered_cost": 1.1,
             "shifted_tap_sums": 1.0, "softmax_argmax_update": 0.7, "bilinear_taps": 0.7, "accumulate_weighted": 0.6,
             "score_from_taps": 0.5, "as_float32_into": 0.3},
    "bf16": {"lstm_update": 3.4, "reweight_factor": 2.9, "group_norm_relu_into": 2.0, "gathered_cost": 1.1,
             "accumulate_weighted": 0.7, "softmax_argmax_update": 0.7, "bilinear_taps": 0.6, "score_from_taps": 0.5,
             "planar_from_pixels": 0.3, "as_float32_into": 0.3},
}
#: Seconds a helper process takes before its first compile (Python, NumPy, numba, numba's set-up): counted in
#: each helper's share.
HELPER_START_SECONDS = 1.5
#: Seconds of the first compile's set-up and the warm-up sweep in this process.
OVERHEAD_SECONDS = 1.5
#: A helper running longer than this is stopped (its kernels are then compiled here).
HELPER_TIMEOUT_SECONDS = 300.0


def signatures(dtype: str) -> dict[str, tuple]:
    """The numba signature of each kernel a sweep of ``dtype`` ("fp32" or "bf16") calls, as the fused engine
    passes its arguments (``tests/model/engines/test_kernel_compile.py`` holds them equal to a real sweep's)."""
    from numba import types

    low = getattr(types, STORAGE[dtype])
    f32, f64, i64 = types.float32, types.float64, types.int64

    def array(element, dims: int, layout: str = "C"):
        return types.Array(element, dims, layout)

    f1, f2, f3, i1, x2 = array(f32, 1), array(f32, 2), array(f32, 3), array(i64, 1), array(low, 2)
    table = {
        "bilinear_taps": (f2, f1, f1, i64, i64, i64, i1, f2),
        "gathered_cost": (f2, i1, f2, i64, i64, x2),
        "shifted_tap_sums": (f2, f1, i64, f2),
        "planar_from_pixels": (x2, f2),
        "reweight_factor": (f3, f3, f64, i64, f3, f2, f1, f32),
        "accumulate_weighted": (f1, x2, f2, types.boolean, f32, x2),
        "lstm_update": (x2, f2, x2, i64, x2, i64, i64, x2),
        "group_norm_relu_into": (x2, i64, f1, f1, f64, x2),
        "as_float32_into": (array(low, 2, "A"), f2),
        "score_from_taps": (f2, f32, i64, f1),
        "softmax_argmax_update": (f1, i64, f1, f1, i1, f1, f1, f1, array(types.boolean, 1)),
    }
    # The reweighting conv's output: float32 as its taps' products (a matrix product), bfloat16 as oneDNN's conv.
    del table["planar_from_pixels" if dtype == "fp32" else "shifted_tap_sums"]
    return table


def shares(dtype: str, names: Sequence[str], count: int) -> list[list[str]]:
    """``dtype``'s kernels ``names`` split into at most ``count`` non-empty lists, the first this process's, the
    others helpers' (each starting at :data:`HELPER_START_SECONDS`), of about equal :data:`COMPILE_COST`: the
    costliest kernel first, each to the lightest list."""
    costs = COMPILE_COST[dtype]
    lists: list[list[str]] = [[] for _ in range(max(1, min(count, len(names))))]
    loads = [0.0] + [HELPER_START_SECONDS] * (len(lists) - 1)
    for name in sorted(names, key=lambda name: -costs.get(name, 1.0)):
        lightest = loads.index(min(loads))
        lists[lightest].append(name)
        loads[lightest] += costs.get(name, 1.0)
    return [share for share in lists if share]


def usable_cores() -> int:
    """The CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def compile_processes(cores: int, load: float) -> int:
    """Processes to compile in: this one, plus one helper per idle core (``cores`` less the ``load``, which
    counts this process: :func:`current_load`). A helper on a busy core only adds its start-up: on Linux the
    scheduler shares the CPU between sessions, so this run's processes together get about one busy core."""
    return max(1, min(cores, int(cores - load + 1.0)))


def current_load(loadavg: Path = Path("/proc/loadavg")) -> float:
    """The 1-minute load average, or the tasks running this instant (``/proc/loadavg``'s fourth field, this
    process among them) where fewer: the average lags for a minute after a job ends, and a first run that
    follows one (a benchmark's previous process, a test) would otherwise compile on one core of two idle
    ones. Without ``loadavg``: ``os.getloadavg``'s average (0 where there is none)."""
    try:
        fields = loadavg.read_text().split()
        return min(float(fields[0]), float(fields[3].split("/")[0]))
    except (OSError, IndexError, ValueError):
        return os.getloadavg()[0] if hasattr(os, "getloadavg") else 0.0


def default_processes() -> int:
    """:func:`compile_processes` for this machine now (:func:`current_load`)."""
    return compile_processes(usable_cores(), current_load())


def expected_seconds(dtype: str, processes: int) -> float:
    """About how long (wall seconds) compiling ``dtype``'s kernels takes in ``processes`` processes on free cores."""
    costs = COMPILE_COST[dtype]
    splits = shares(dtype, list(costs), processes)
    costliest = max(sum(costs[name] for name in share) + (HELPER_START_SECONDS if index else 0.0)
                    for index, share in enumerate(splits))
    return costliest + OVERHEAD_SECONDS


def _compiled(kernels: ModuleType, dtype: str, name: str) -> bool:
    """Whether this process already holds kernel ``name`` for ``dtype``."""
    return signatures(dtype)[name] in [tuple(signature) for signature in getattr(kernels, name).signatures]


def _compile_here(kernels: ModuleType, dtype: str, names: Sequence[str]) -> None:
    table = signatures(dtype)
    for name in names:
        getattr(kernels, name).compile(table[name])


def _cache_writable(kernels: ModuleType) -> bool:
    """Whether numba can write the kernels' cache folder (where helpers would leave their work)."""
    cache = getattr(kernels.lstm_update, "_cache", None)
    path = getattr(cache, "_cache_path", None)
    return bool(path) and os.path.isdir(path) and os.access(path, os.W_OK)


def compile_kernels(dtype: str, processes: int | None = None, python: str = sys.executable) -> int:
    """Compiles (or loads from the cache) every kernel a sweep of ``dtype`` calls, in ``processes`` processes
    at once (default: :func:`default_processes`, at most one per kernel); returns how many helper processes
    finished their share. One process where the cache folder is not writable; ``python`` runs the helpers."""
    from numba.core import config

    from aarmvs.model.engines import numba_kernels

    names = [name for name in signatures(dtype) if not _compiled(numba_kernels, dtype, name)]
    if not names:
        return 0
    count = default_processes() if processes is None else processes
    if not _cache_writable(numba_kernels):
        count = 1
    own, *others = shares(dtype, names, count)
    environment = _helper_environment(config.CACHE_DIR)
    helpers = [helper for helper in (_start([python, "-m", __name__, dtype, *share], environment) for share in others)
               if helper is not None]
    try:
        _compile_here(numba_kernels, dtype, own)
        deadline = time.monotonic() + HELPER_TIMEOUT_SECONDS
        finished = sum(_wait(helper, deadline) for helper in helpers)
    finally:  # an error or Ctrl-C here stops the helpers too
        for helper in helpers:
            if helper.poll() is None:
                helper.kill()
                helper.wait()
    _compile_here(numba_kernels, dtype, [name for share in others for name in share])  # the cache, or compiled here
    return finished


def _helper_environment(cache_dir: str) -> dict[str, str]:
    """This environment, with this process's numba cache folder and this copy of ``aarmvs`` first on the path
    (the cache entries are keyed by the kernels' source file)."""
    import aarmvs

    environment = dict(os.environ)
    if cache_dir:
        environment["NUMBA_CACHE_DIR"] = cache_dir
    source_root = os.path.dirname(os.path.dirname(os.path.abspath(aarmvs.__file__)))
    environment["PYTHONPATH"] = os.pathsep.join(filter(None, [source_root, environment.get("PYTHONPATH")]))
    return environment


def _start(command: list[str], environment: dict[str, str]) -> subprocess.Popen | None:
    """A helper process (no output: a pipe nobody reads while this process compiles could fill); ``None`` where it
    cannot start (its kernels are then compiled here)."""
    try:
        return subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL, env=environment)
    except OSError as error:
        log.debug("kernel compile helper %s did not start (%s): its kernels are compiled here", command, error)
        return None


def _wait(helper: subprocess.Popen, deadline: float) -> bool:
    """Whether ``helper`` exits cleanly before ``deadline`` (``time.monotonic``); stops it if not."""
    try:
        helper.wait(timeout=max(0.0, deadline - time.monotonic()))
    except subprocess.TimeoutExpired:
        helper.kill()
        helper.wait()
        log.debug("kernel compile helper %s stopped after %.0f s: its kernels are compiled here",
                  helper.args, HELPER_TIMEOUT_SECONDS)
        return False
    if helper.returncode != 0:
        log.debug("kernel compile helper %s failed (exit %s): its kernels are compiled here", helper.args,
                  helper.returncode)
    return helper.returncode == 0


def main(arguments: Sequence[str]) -> int:
    """A helper: compiles the named kernels of a dtype into the cache (``DTYPE NAME...``)."""
    from aarmvs.model.engines import numba_kernels

    dtype, *names = arguments
    _compile_here(numba_kernels, dtype, names)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
