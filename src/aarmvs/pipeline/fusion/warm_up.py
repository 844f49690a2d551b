"""The compiled fusion kernels made ready while the depth stage runs, on a first run.

``aarmvs reconstruct`` fuses on the CPU through numba kernels (:mod:`.compiled`) that compile once per numba
version and CPU (14-20 CPU s here). On a first run :func:`compiled_meanwhile` gives the depth stage a helper
that it starts once its own kernels are loaded and its timing probe is done (so that neither they nor the
plan's estimate share the cores with it): ``python -m aarmvs.pipeline.fusion.warm_up``, at a lower
priority and on one thread, compiles them into the shared cache
(:func:`aarmvs.pipeline.fusion.fuse.warm_up_compiled_kernels`), so that fusion then only loads them. A helper that fails or is stopped leaves fusion to compile them itself.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager

import torch

from aarmvs.model.engines.kernel_cache import will_compile
from aarmvs.progress import log

#: The helper's niceness (the depth workers come first).
HELPER_NICENESS = 10
#: A helper still at work this long after the depth stage is stopped.
HELPER_TIMEOUT_SECONDS = 300.0


class KernelHelper:
    """The helper process that compiles the fusion kernels, when they are wanted on ``device`` (None: this
    process does not fuse) and not cached yet."""

    def __init__(self, device: torch.device | None) -> None:
        from aarmvs.pipeline.fusion import compiled

        self.wanted = device is not None and device.type == "cpu" and will_compile(compiled.KERNELS, compiled.SOURCE)
        self.process: subprocess.Popen | None = None

    def start(self) -> None:
        """Starts the helper (once; nothing when it is not wanted), niced, on one thread."""
        if not self.wanted or self.process is not None:
            return
        environment = {**os.environ, "OMP_NUM_THREADS": "1"}
        try:
            self.process = subprocess.Popen([sys.executable, "-m", "aarmvs.pipeline.fusion.warm_up"], env=environment,
                                            stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                            stderr=subprocess.DEVNULL)
        except OSError:  # fusion then compiles them itself
            self.wanted = False
            return
        try:
            os.setpriority(os.PRIO_PROCESS, self.process.pid, HELPER_NICENESS)
        except (AttributeError, OSError):  # not POSIX, or the helper has ended already
            pass

    def finish(self, show: bool) -> None:
        """Waits for a started helper, saying so when it is still at work; one that takes longer than
        :data:`HELPER_TIMEOUT_SECONDS` is stopped (fusion then compiles what it did not cache)."""
        if self.process is not None and self.process.poll() is None:
            log("waiting for the CPU fusion kernels to finish compiling (once per numba version and CPU)", show)
            try:
                self.process.wait(timeout=HELPER_TIMEOUT_SECONDS)
            except subprocess.TimeoutExpired:
                self.stop()

    def stop(self) -> None:
        if self.process is not None:
            self.process.kill()
            self.process.wait()


@contextmanager
def compiled_meanwhile(device: torch.device | None, show: bool) -> Iterator[KernelHelper]:
    """Within: a :class:`KernelHelper` for ``device`` that the block starts when the cores can spare it (after
    the depth stage's own kernels and its timing probe). At the end of the block this waits for the helper,
    or stops it when the block raised."""
    helper = KernelHelper(device)
    try:
        yield helper
    except BaseException:
        helper.stop()
        raise
    helper.finish(show)


if __name__ == "__main__":
    from aarmvs.pipeline.fusion.fuse import warm_up_compiled_kernels

    torch.set_num_threads(1)
    warm_up_compiled_kernels()
