"""The kernels a sweep calls, compiled in several processes at once into the cache the sweep then loads."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from aarmvs.model.engines import kernel_compile
from tests.support import kernel_cache_without


@pytest.mark.parametrize("dtype", ["fp32", "bf16"])
def test_each_dtype_has_a_cost_for_each_kernel_it_calls(dtype: str) -> None:
    assert sorted(kernel_compile.COMPILE_COST[dtype]) == sorted(kernel_compile.signatures(dtype))


@pytest.mark.parametrize("dtype", ["fp32", "bf16"])
def test_shares_are_disjoint_covering_and_balanced(dtype: str) -> None:
    costs = kernel_compile.COMPILE_COST[dtype]
    names = list(costs)
    for count in (1, 2, 3, 16):
        shares = kernel_compile.shares(dtype, names, count)
        assert sorted(name for share in shares for name in share) == sorted(names)
        assert len(shares) == min(count, len(names))
    own, helper = (sum(costs[name] for name in share) for share in kernel_compile.shares(dtype, names, 2))
    helper += kernel_compile.HELPER_START_SECONDS  # a helper starts later
    assert abs(own - helper) <= min(costs.values())
    assert kernel_compile.shares(dtype, [], 2) == []


@pytest.mark.parametrize("dtype", ["fp32", "bf16"])
def test_expected_seconds_fall_with_processes_down_to_one_kernel_per_process(dtype: str) -> None:
    costs = kernel_compile.COMPILE_COST[dtype]
    one, two = kernel_compile.expected_seconds(dtype, 1), kernel_compile.expected_seconds(dtype, 2)
    assert one == pytest.approx(sum(costs.values()) + kernel_compile.OVERHEAD_SECONDS)
    overhead, start = kernel_compile.OVERHEAD_SECONDS, kernel_compile.HELPER_START_SECONDS
    assert two <= (one - overhead + start) / 2 + overhead + min(costs.values())  # about half, the helper's start counted
    costliest, second = sorted(costs.values(), reverse=True)[:2]  # one kernel per process: this one the costliest
    assert kernel_compile.expected_seconds(dtype, 16) == pytest.approx(
        max(costliest, kernel_compile.HELPER_START_SECONDS + second) + kernel_compile.OVERHEAD_SECONDS)


def test_one_process_per_idle_core_plus_this_one() -> None:
    assert kernel_compile.compile_processes(2, 0.2) == 2  # a quiet machine, this process running
    assert kernel_compile.compile_processes(2, 1.0) == 2
    assert kernel_compile.compile_processes(2, 1.5) == 1  # another job on a core
    assert kernel_compile.compile_processes(2, 5.0) == 1
    assert kernel_compile.compile_processes(16, 3.5) == 13 and kernel_compile.compile_processes(16, 0.0) == 16
    assert kernel_compile.compile_processes(1, 0.0) == 1


def test_the_load_is_the_running_tasks_where_the_average_still_counts_a_job_that_ended(tmp_path: Path) -> None:
    loadavg = tmp_path / "loadavg"
    loadavg.write_text("1.07 0.84 1.80 1/345 1234\n")  # a job just ended: this process alone runs
    assert kernel_compile.current_load(loadavg) == 1.0
    assert kernel_compile.compile_processes(2, kernel_compile.current_load(loadavg)) == 2
    loadavg.write_text("0.50 0.84 1.80 3/345 1234\n")  # a burst now: the average decides
    assert kernel_compile.current_load(loadavg) == 0.5
    average = os.getloadavg()[0]
    loadavg.write_text("garbled\n")
    assert kernel_compile.current_load(loadavg) == pytest.approx(average, abs=0.5)
    assert kernel_compile.current_load(tmp_path / "missing") == pytest.approx(average, abs=0.5)


def _first_run(cache: Path, dtype: str, python: str, processes: int = 2) -> list[str]:
    """A fresh process with ``$AARMVS_CACHE`` at ``cache``: compile_kernels in ``processes``, then the warm-up
    sweep. Prints: helpers finished, the kernels compile_kernels left to the sweep (neither compiled nor loaded
    by it), kernels loaded from the cache, kernels compiled here, the kernels whose compiled signatures after
    the sweep differ from ``signatures(dtype)``, and the test kernels compiled."""
    script = (
        "import torch\n"
        "from aarmvs.model.engines import kernel_compile, numba_kernels\n"
        "from aarmvs.model.inference import InferenceSettings\n"
        "from aarmvs.model.network import AARMVSNet\n"
        "from aarmvs.pipeline.depth.predictor import DepthPredictor\n"
        f"finished = kernel_compile.compile_kernels({dtype!r}, processes={processes}, python={python!r})\n"
        f"left = sorted(name for name in kernel_compile.signatures({dtype!r})\n"
        f"              if not kernel_compile._compiled(numba_kernels, {dtype!r}, name))\n"
        f"dtype = torch.{'bfloat16' if dtype == 'bf16' else 'float32'}\n"
        "DepthPredictor(AARMVSNet(), torch.device('cpu'), InferenceSettings(dtype=dtype)).warm_up()\n"
        f"table = kernel_compile.signatures({dtype!r})\n"
        "kernels = {name: getattr(numba_kernels, name) for name in table}\n"
        "loaded = sorted(name for name, k in kernels.items() if k.stats.cache_hits and not k.stats.cache_misses)\n"
        "compiled = sorted(name for name, k in kernels.items() if k.stats.cache_misses)\n"
        "other = sorted(name for name, k in kernels.items() if [tuple(s) for s in k.signatures] != [table[name]])\n"
        "print(finished, *(','.join(names) or '-' for names in (left, loaded, compiled, other)),\n"
        "      len(numba_kernels.transcendentals.signatures))\n"
    )
    environment = {key: value for key, value in os.environ.items() if key != "NUMBA_CACHE_DIR"}
    environment["AARMVS_CACHE"] = str(cache)
    result = subprocess.run([sys.executable, "-c", script], env=environment, capture_output=True, text=True,
                            timeout=600)
    assert result.returncode == 0, result.stderr
    return result.stdout.split()


@pytest.mark.slow
def test_helpers_fill_the_cache_that_the_sweep_then_loads(tmp_path: Path) -> None:
    """float32 on an empty cache in ``$AARMVS_CACHE/numba``: the helper's share is loaded from the cache, not
    compiled, the parent compiles only its own share, and the sweep needs no signature beyond the table (nor
    the test kernels); the marker says fp32 only. A second process (its helper failing) loads every kernel from the cache."""
    kernels = sorted(kernel_compile.signatures("fp32"))
    own, helper = kernel_compile.shares("fp32", kernels, 2)
    assert _first_run(tmp_path, "fp32", sys.executable) == ["1", "-", ",".join(sorted(helper)),
                                                            ",".join(sorted(own)), "-", "0"]
    folder = tmp_path / "numba"
    assert list(folder.rglob("*.nbi")) and list(folder.glob("aarmvs-kernels-fp32-*.ok"))
    assert not list(folder.glob("aarmvs-kernels-bf16-*.ok"))
    assert _first_run(tmp_path, "fp32", "/bin/false") == ["0", "-", ",".join(kernels), "-", "-", "0"]


@pytest.fixture(scope="module")
def bf16_kernels_cached() -> Path:
    """numba's cache folder of the kernels, holding bfloat16's (a warm-up in this process loads them from there,
    or compiles them into it where they are not cached yet)."""
    import torch

    from aarmvs.model.engines import numba_kernels
    from aarmvs.model.inference import InferenceSettings
    from aarmvs.model.network import AARMVSNet
    from aarmvs.pipeline.depth.predictor import DepthPredictor

    DepthPredictor(AARMVSNet(), torch.device("cpu"), InferenceSettings(dtype=torch.bfloat16)).warm_up()
    return Path(numba_kernels.lstm_update._cache._cache_path)


@pytest.mark.slow
def test_a_failing_helper_leaves_its_kernels_to_the_parent(tmp_path: Path, bf16_kernels_cached: Path) -> None:
    """bfloat16 in one process per kernel, each helper exiting with an error at once, on a cache that lacks one
    helper's kernel (a copy of the warm cache less that kernel, the cheapest: 0.3 of 12.5 CPU s for them all, so
    that it alone is to compile): the parent compiles it itself (before the sweep) and loads the others, and the
    sweep needs no signature beyond the table."""
    kernels = sorted(kernel_compile.signatures("bf16"))
    *_, (missing,) = kernel_compile.shares("bf16", kernels, len(kernels))
    kernel_cache_without(bf16_kernels_cached, tmp_path / "numba", [missing])
    loaded = ",".join(name for name in kernels if name != missing)
    assert _first_run(tmp_path, "bf16", "/bin/false", len(kernels)) == ["0", "-", loaded, missing, "-", "0"]


def test_a_helper_that_cannot_start_is_none(tmp_path: Path) -> None:
    """compile_kernels then compiles that helper's share itself (as for a failing one, above)."""
    assert kernel_compile._start([str(tmp_path / "missing-python"), "-c", "pass"], dict(os.environ)) is None
    started = kernel_compile._start([sys.executable, "-c", "raise SystemExit(3)"], dict(os.environ))
    assert started is not None and not kernel_compile._wait(started, deadline=float("inf"))
    assert started.returncode == 3
