"""The compiled fusion kernels' warm-up: it compiles what a real fusion calls, and on a cold cache a helper
process compiles them beside the depth stage, leaving the marker that says they are cached."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from numba.core.registry import CPUDispatcher

from aarmvs.model.engines.kernel_cache import will_compile
from aarmvs.pipeline.fusion import compiled
from aarmvs.pipeline.fusion.fuse import FusionOptions, fuse_scene, warm_up_compiled_kernels
from tests.pipeline.fusion.test_compiled import noisy_scene
from tests.support import ROOT, kernel_cache_without


def kernel_signatures() -> dict[str, int]:
    return {name: len(kernel.signatures) for name, kernel in vars(compiled).items() if isinstance(kernel, CPUDispatcher)}


def test_the_warm_up_compiles_every_kernel_a_fusion_calls() -> None:
    warm_up_compiled_kernels()
    after_warm_up = kernel_signatures()
    # The kernels Python calls (those they call are compiled into them when loaded from the cache).
    assert all(after_warm_up[name] == 1 for name in ("_consistency_rows", "_points_rows", "_contrast_rows"))
    assert not will_compile(compiled.KERNELS, compiled.SOURCE)
    depths, confidences, cameras, images, pairs = noisy_scene(views=3)
    fuse_scene(depths, confidences, cameras, images, pairs, FusionOptions(), engine="compiled")
    assert kernel_signatures() == after_warm_up  # nothing left to compile


#: The kernel a cache is missing in the helper's test: the cheapest to compile (1.2 of the 14-20 CPU s of them
#: all, on a 2-core AMD EPYC 7551, Zen 1); which one the helper compiles does not change what is tested.
MISSING_KERNEL = "_contrast_rows"


@pytest.mark.slow
def test_a_cache_without_the_marker_is_filled_by_a_helper_beside_the_block(tmp_path: Path) -> None:
    """In a fresh process with a cache that has no marker and lacks a kernel (a copy of this process's warm
    cache less that kernel, so that the helper compiles one kernel, not all): the block starts a helper and
    waits for it at its end; after it, the missing kernel is cached and the marker is there (the helper's
    work: the block itself compiles and loads nothing), so a second block wants none."""
    warm_up_compiled_kernels()
    cached = Path(getattr(compiled, MISSING_KERNEL)._cache._cache_path)
    kernel_cache_without(cached, tmp_path / "cache", [MISSING_KERNEL])
    script = textwrap.dedent("""
        import torch
        from aarmvs.model.engines.kernel_cache import will_compile
        from aarmvs.pipeline.fusion import compiled
        from aarmvs.pipeline.fusion.warm_up import compiled_meanwhile
        assert will_compile(compiled.KERNELS, compiled.SOURCE)
        with compiled_meanwhile(torch.device("cpu"), show=True) as helper:
            helper.start()
        with compiled_meanwhile(torch.device("cpu"), show=True) as cached:
            assert not cached.wanted
        assert not will_compile(compiled.KERNELS, compiled.SOURCE)
        print("signatures", sum(len(k.signatures) for k in vars(compiled).values() if hasattr(k, "signatures")))
    """)
    environment = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "cache"), "PYTHONPATH": str(ROOT / "src")}
    done = subprocess.run([sys.executable, "-c", script], env=environment, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert "signatures 0" in done.stdout  # compiled by the helper, not here
    assert "waiting for the CPU fusion kernels to finish compiling" in done.stderr
    assert any((tmp_path / "cache").rglob(f"*.{MISSING_KERNEL}-*.nbi"))  # not in the copy: the helper's
