"""Where the compiled kernels are cached and how a run knows before it starts whether it will compile them."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from aarmvs.model.engines import kernel_cache


def test_cache_folder_follows_numba_then_aarmvs_then_home(monkeypatch, tmp_path: Path) -> None:
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.delenv("AARMVS_CACHE", raising=False)
    assert kernel_cache.cache_folder() == Path.home() / ".cache" / "aarmvs" / "numba"
    monkeypatch.setenv("AARMVS_CACHE", str(tmp_path / "aarmvs"))
    assert kernel_cache.cache_folder() == tmp_path / "aarmvs" / "numba"
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "numba"))
    assert kernel_cache.cache_folder() == tmp_path / "numba"


def test_marker_per_dtype(monkeypatch, tmp_path: Path) -> None:
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("AARMVS_CACHE", str(tmp_path))
    assert kernel_cache.will_compile("fp32") and kernel_cache.will_compile("bf16")
    kernel_cache.record_compiled("fp32")
    assert not kernel_cache.will_compile("fp32") and kernel_cache.will_compile("bf16")
    markers = list((tmp_path / "numba").glob("aarmvs-kernels-fp32-*.ok"))
    assert len(markers) == 1


def test_marker_follows_the_kernels_source(monkeypatch, tmp_path: Path) -> None:
    """numba recompiles when the kernels' source changes (its time stamp), so the marker no longer counts."""
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    monkeypatch.setenv("AARMVS_CACHE", str(tmp_path))
    source = tmp_path / "numba_kernels.py"
    source.write_text("# a copy\n")
    monkeypatch.setattr(kernel_cache, "_kernels_source", lambda: source)
    kernel_cache.record_compiled("fp32")
    assert not kernel_cache.will_compile("fp32")
    os.utime(source, ns=(1, 1))
    assert kernel_cache.will_compile("fp32")


@pytest.mark.slow
def test_a_fresh_process_caches_its_kernels_in_the_aarmvs_folder(tmp_path: Path) -> None:
    """Only the float32 kernels a float32 sweep calls are compiled, into ``$AARMVS_CACHE/numba``; a second
    process loads them instead of compiling (numba counts cache hits)."""
    script = (
        "import torch\n"
        "from aarmvs.model.engines import numba_kernels\n"
        "from aarmvs.model.inference import InferenceSettings\n"
        "from aarmvs.model.network import AARMVSNet\n"
        "from aarmvs.pipeline.depth.predictor import DepthPredictor\n"
        "DepthPredictor(AARMVSNet(), torch.device('cpu'), InferenceSettings(dtype=torch.float32)).warm_up()\n"
        "hits = sum(sum(k.stats.cache_hits.values()) for k in (numba_kernels.lstm_update, numba_kernels.gathered_cost))\n"
        "print(hits, len(numba_kernels.transcendentals.signatures))\n"
    )
    environment = {key: value for key, value in os.environ.items() if key != "NUMBA_CACHE_DIR"}
    environment["AARMVS_CACHE"] = str(tmp_path)
    runs = [subprocess.run([sys.executable, "-c", script], env=environment, capture_output=True, text=True, check=True)
            .stdout.split() for _ in range(2)]
    assert runs[0] == ["0", "0"] and runs[1] == ["2", "0"]  # compiled, then loaded; the test kernels never
    assert list((tmp_path / "numba").rglob("*.nbi")) and list((tmp_path / "numba").glob("aarmvs-kernels-fp32-*.ok"))
    assert not list((tmp_path / "numba").glob("aarmvs-kernels-bf16-*.ok"))
