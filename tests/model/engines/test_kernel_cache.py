"""Where the compiled kernels are cached and how a run knows before it starts whether it will compile them."""

from __future__ import annotations

import os
from pathlib import Path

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
