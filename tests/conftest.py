"""Fixtures shared by the test modules, and how the suite splits over processes (pytest-xdist).

``make test`` runs ``pytest -n auto --dist loadgroup``: tests go to one worker process per core, except
that the tests of one ``xdist_group`` share a worker. The tests that use the session's
``fast_reconstruction`` are put in one group here, so that it is built once, not once per worker; a module
whose module-scoped fixture costs more than its tests names a group of its own in its ``pytestmark``
(the demo's run, for one). Any other module-scoped fixture is built at most once per worker that runs
tests of its module (twice on two cores), which costs less than running its module's tests on one core
would. xdist hands out the groups first (the largest first), then single tests in collection order:
the modules with a slow test are moved to the front here, so that the long tests start early and the
short ones fill the gaps at the end instead of one long test running alone. Each worker's torch gets
its share of the cores, so that workers do not oversubscribe the CPU.
"""

from __future__ import annotations

import os

import pytest
import torch

#: The group of the tests that share the session's generated reconstruction (built once).
RECONSTRUCTION_GROUP = "fast_reconstruction"


def pytest_configure(config) -> None:
    workers = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
    if workers > 1:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
        torch.set_num_threads(max(1, cores // workers))


@pytest.hookimpl(trylast=True)  # after pytest's own ordering by fixtures, which this keeps within modules
def pytest_collection_modifyitems(items) -> None:
    for item in items:
        if "fast_reconstruction" in getattr(item, "fixturenames", ()):
            item.add_marker(pytest.mark.xdist_group(RECONSTRUCTION_GROUP))
    items[:] = slow_modules_first(items)


def slow_modules_first(items: list) -> list:
    """``items`` with the modules that hold a test marked ``slow`` first; the order within a module, and
    among the modules of each kind, kept (so that a module-scoped fixture is set up once per worker)."""
    def module(item) -> str:
        return item.nodeid.split("::")[0]

    slow = {module(item) for item in items if item.get_closest_marker("slow") is not None}
    return sorted(items, key=lambda item: module(item) not in slow)


@pytest.fixture(scope="module")
def single_thread():
    """One torch thread for the module: tiny tensors gain nothing from a second one, and on a shared
    CPU waiting for it costs more than it gives. Use with ``pytest.mark.usefixtures``."""
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.fixture(scope="session")
def fast_reconstruction(tmp_path_factory):
    """A generated scene and its ``reconstruct --preset fast`` output (see ``tests/reconstructed.py``)."""
    from tests.reconstructed import reconstruct_fast_scene

    return reconstruct_fast_scene(tmp_path_factory.mktemp("fast"))
