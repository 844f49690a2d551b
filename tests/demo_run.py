"""The demo's run (``aarmvs demo``, about 150 CPU seconds), made once per test process.

``tests/pipeline/run/test_demo.py`` checks its results. Its first step renders the default synthetic
scene (7 views at 640x512, seed 0) with :func:`aarmvs.synthetic.scene.generate_scene`; the CPU
seconds of that call are recorded, so that ``tests/synthetic/test_scene.py`` checks the default scene's
rendering time on the same render instead of rendering it a second time when both run in one process
(both are in the ``demo`` xdist group).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from tests.support import SHARED

DATA = SHARED / "data"
#: The xdist group of every test that reads the demo's run.
GROUP = "demo"


@dataclass(frozen=True)
class DemoRun:
    output: Path
    exit_code: int
    #: CPU seconds (every thread of this process) of the demo's ``generate_scene`` call.
    scene_cpu_seconds: float


_RUNS: dict[str, DemoRun] = {}


def demo_run_once(tmp_path_factory) -> DemoRun:
    """``aarmvs demo -o DIR --quiet --data ../shared/data``, run in this process the first time it is asked for."""
    from aarmvs.errors import AarmvsError
    from aarmvs.model.weights import find_released

    try:
        find_released("dtu")
    except AarmvsError:
        pytest.skip("needs the released DTU weights (../shared/weights/model_dtu_v2.ckpt)")
    if "demo" not in _RUNS:
        _RUNS["demo"] = _run_demo(tmp_path_factory.mktemp("demo") / "demo_output")
    return _RUNS["demo"]


def _run_demo(output: Path) -> DemoRun:
    from aarmvs.cli import main
    from aarmvs.synthetic import scene

    generate_scene, seconds = scene.generate_scene, []

    def timed_generate_scene(*args, **kwargs):  # the real function, timed
        start = time.process_time()
        path = generate_scene(*args, **kwargs)
        seconds.append(time.process_time() - start)
        return path

    scene.generate_scene = timed_generate_scene
    try:
        code = main(["demo", "-o", str(output), "--quiet", "--data", str(DATA)])
    finally:
        scene.generate_scene = generate_scene
    assert len(seconds) == 1, "the demo generates its scene once"
    return DemoRun(output, code, seconds[0])


def demo_selected(session) -> bool:
    """Whether this run of pytest runs the demo anyway: it includes a test of the demo's run (a test using
    ``test_demo.py``'s ``demo_run`` fixture) and the released weights are there."""
    from aarmvs.errors import AarmvsError
    from aarmvs.model.weights import find_released

    try:
        find_released("dtu")
    except AarmvsError:
        return False
    return any("demo_run" in getattr(item, "fixturenames", ()) for item in session.items)
