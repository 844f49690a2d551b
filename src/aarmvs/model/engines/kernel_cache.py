"""Where the compiled CPU kernels are cached on disk, and whether a run's dtype will have to compile them.

numba compiles each kernel on its first call and caches the machine code (``cache=True``). The cache
folder is ``$NUMBA_CACHE_DIR`` when the user set it, else ``$AARMVS_CACHE/numba`` (default
``~/.cache/aarmvs/numba``): outside the installed package, which may be read-only, and one folder for
every process (the depth stage's workers are forked after the parent has loaded the kernels, so they
never compile). Where that folder cannot be created numba falls back to its own locations.

numba decides per kernel and signature whether its cache entry is valid (the source file's time
stamp and size, the CPU). To say *before* a run whether it will compile, the warm-up records a
marker per dtype (:func:`record_compiled`) keyed by the same facts; :func:`will_compile` checks it.
Other kernel modules (fusion's, :mod:`aarmvs.pipeline.fusion.compiled`) keep markers of their own,
named by their source file.
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path

#: The user's choice of numba cache folder (numba's own variable).
NUMBA_CACHE_ENV = "NUMBA_CACHE_DIR"
#: The project's cache root (shared with the downloaded weights).
CACHE_ENV = "AARMVS_CACHE"


def cache_folder() -> Path:
    """The folder numba caches the kernels in (see the module notes)."""
    if os.environ.get(NUMBA_CACHE_ENV):
        return Path(os.environ[NUMBA_CACHE_ENV])
    root = os.environ.get(CACHE_ENV)
    return (Path(root) if root else Path.home() / ".cache" / "aarmvs") / "numba"


def use_cache_folder() -> None:
    """Points numba's cache at :func:`cache_folder`; call before the kernels are decorated."""
    from numba.core import config

    if not os.environ.get(NUMBA_CACHE_ENV):
        config.CACHE_DIR = str(cache_folder())


def _kernels_source() -> Path:
    return Path(__file__).with_name("numba_kernels.py")


def _marker(dtype: str, source: Path | None = None) -> Path:
    """The marker file of ``dtype``'s kernels in ``source`` (default: the sweep's), named by what numba's cache
    entries depend on: the kernels' source (time stamp and size, as numba checks it), numba's and Python's
    versions, the CPU and its features."""
    import numba
    from llvmlite import binding

    from aarmvs.model.engines import numba_kernels  # noqa: F401  (sets NUMBA_CPU_FEATURES on AVX-512 CPUs)

    source = source or _kernels_source()
    status = source.stat()
    facts = (f"{status.st_mtime_ns} {status.st_size} {numba.__version__} {sys.version_info[:2]} "
             f"{binding.get_host_cpu_name()} "
             f"{binding.get_host_cpu_features().flatten()} {os.environ.get('NUMBA_CPU_NAME', '')} "
             f"{os.environ.get('NUMBA_CPU_FEATURES', '')} {source.resolve()}")
    key = hashlib.sha256(facts.encode()).hexdigest()[:16]
    return cache_folder() / f"aarmvs-kernels-{dtype}-{key}.ok"


def will_compile(dtype: str, source: Path | None = None) -> bool:
    """True when the kernels ``dtype`` ("fp32" or "bf16") needs are not known to be in the cache (``source``:
    another kernel module, see the module notes)."""
    try:
        return not _marker(dtype, source).is_file()
    except (ImportError, OSError):
        return True


def record_compiled(dtype: str, source: Path | None = None) -> None:
    """Records that ``dtype``'s kernels (in ``source``) are compiled and cached (after a warm-up); best effort."""
    try:
        marker = _marker(dtype, source)
        marker.parent.mkdir(parents=True, exist_ok=True)
        marker.touch()
    except (ImportError, OSError):
        pass
