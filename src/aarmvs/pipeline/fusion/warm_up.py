"""The compiled fusion kernels made ready while the depth stage runs, on a first run.

``aarmvs reconstruct`` fuses on the CPU through numba kernels (:mod:`.compiled`) that compile once per numba
version and CPU (about 14 CPU s). On a first run :func:`compiled_meanwhile` starts
``python -m aarmvs.pipeline.fusion.warm_up`` beside the depth stage, at a lower priority and on one thread:
it compiles them into the shared cache (:func:`aarmvs.pipeline.fusion.fuse.warm_up_compiled_kernels`), so
that fusion then only loads them. A helper that fails or is stopped leaves fusion to compile them itself.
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


@contextmanager
def compiled_meanwhile(device: torch.device, show: bool) -> Iterator[None]:
    """Within: the fusion kernels compile in a helper process when fusion will run them on ``device`` and they
    are not cached yet. At the end of the block this waits for the helper (saying so when it is still at
    work), or stops it when the block raised."""
    from aarmvs.pipeline.fusion import compiled

    if device.type != "cpu" or not will_compile(compiled.KERNELS, compiled.SOURCE):
        yield
        return
    environment = {**os.environ, "OMP_NUM_THREADS": "1"}
    helper = subprocess.Popen([sys.executable, "-m", "aarmvs.pipeline.fusion.warm_up"], env=environment,
                              stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        os.setpriority(os.PRIO_PROCESS, helper.pid, HELPER_NICENESS)
    except (AttributeError, OSError):  # not POSIX, or the helper has ended already
        pass
    try:
        yield
    except BaseException:
        helper.kill()
        helper.wait()
        raise
    if helper.poll() is None:
        log("waiting for the CPU fusion kernels to finish compiling (once per numba version and CPU)", show)
        helper.wait()


if __name__ == "__main__":
    from aarmvs.pipeline.fusion.fuse import warm_up_compiled_kernels

    torch.set_num_threads(1)
    warm_up_compiled_kernels()
