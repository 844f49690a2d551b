"""Depth maps on every CPU core: one worker process per physical core, each with one torch thread.

One process with several intra-op threads keeps the second core mostly waiting on this kind of
network (OpenMP barriers stall whenever a thread is descheduled); whole reference views in separate
single-threaded processes do not synchronise at all. How it works:

- the parent reads the scene, loads the weights and then forks the workers (they share the weights
  copy-on-write and never read the scene themselves);
- only the parent decodes and prepares images (:class:`ViewLoader`, ahead of need, each once while the
  tasks in flight use it) and hands each worker one whole task at a time: the reference, its sources
  and their hypotheses, on that worker's own queue. The workers start at evenly spaced positions of
  the run's order, and a worker that finishes gets the remaining reference whose views overlap most
  with the views of its last two tasks (their features are in its cache; :class:`Schedule`):
  neighbouring references share most of their sources, so few features are computed by two workers.
  A worker holds one task at a time, so none waits in one worker's queue while another is idle, and
  memory stays bounded for any scene;
- each worker computes the depth map with its own feature cache (``feature_cache_mb / workers`` each,
  so the total stays within the budget) and writes the view's files itself, atomically, the two PFMs
  last: a finished view survives whatever happens to the run;
- the parent counts finished views on one progress bar; Ctrl-C (or any error) stops every worker at
  once (SIGTERM; a worker removes its temporary files on the way out), and the first worker error
  ends the run as one line naming the view.

The outputs equal a single worker's bit for bit: the same code computes each view, and the network
is deterministic on the CPU for any thread count.
"""

from __future__ import annotations

import math
import multiprocessing
import multiprocessing.queues
import os
import queue
import signal
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator, Literal, Sequence

import numpy as np
import torch

from aarmvs.device import resolve_device
from aarmvs.errors import AarmvsError
from aarmvs.geometry.camera import Camera
from aarmvs.io.scene import Scene
from aarmvs.pipeline.depth.options import DepthOptions, PrepareOptions
from aarmvs.pipeline.depth.outputs import ViewComputer
from aarmvs.pipeline.depth.predictor import DepthPredictor, FeatureCache
from aarmvs.pipeline.depth.prepare import PreparedView, ViewLoader
from aarmvs.pipeline.depth.views import ViewPlan
from aarmvs.progress import progress_counter

#: Seconds the parent waits for a message before checking that every worker is still alive.
POLL_SECONDS = 0.2
#: Seconds a stopped worker gets to clean up before it is killed.
STOP_GRACE_SECONDS = 5.0


# How many -----------------------------------------------------------------------------------------------
def physical_cores() -> int:
    """The physical cores this process may run on.

    The CPUs of its affinity set (``os.sched_getaffinity``), hyper-thread siblings counted once (Linux
    sysfs topology: package and core id), at most the cgroup CPU quota (``cpu.max``); the logical CPU
    count where the topology cannot be read.
    """
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        cpus = list(range(os.cpu_count() or 1))
    cores: set[tuple[str, str]] = set()
    for cpu in cpus:
        topology = Path(f"/sys/devices/system/cpu/cpu{cpu}/topology")
        try:
            cores.add(((topology / "physical_package_id").read_text().strip(), (topology / "core_id").read_text().strip()))
        except OSError:
            cores = {(str(cpu), "") for cpu in cpus}
            break
    return max(1, min(len(cores), cgroup_cpu_limit() or len(cores)))


def cgroup_cpu_limit(path: Path = Path("/sys/fs/cgroup/cpu.max")) -> int | None:
    """Whole CPUs allowed by the cgroup v2 quota (``"quota period"``, rounded up); None without a quota."""
    try:
        quota, period = path.read_text().split()[:2]
        return max(1, math.ceil(int(quota) / int(period)))
    except (OSError, ValueError):  # absent, unreadable, or "max" (no quota)
        return None


def resolved_workers(options: DepthOptions, device: torch.device | None = None) -> int:
    """Worker processes for ``options`` on ``device`` (default: ``options.device``).

    On the CPU, ``"auto"`` means the physical cores shared among this machine's torchrun ranks
    (``LOCAL_WORLD_SIZE``), at least one. On CUDA each process drives one GPU: one worker (several GPUs
    run as several torchrun ranks); asking for more there is an error. ``options`` are validated.
    """
    requested = options.workers
    device = device if device is not None else resolve_device(options.device)
    if device.type != "cpu":
        if requested not in ("auto", 1):
            raise AarmvsError(f"--workers {requested}: on {device.type} each process drives one device; "
                              "for several GPUs run torchrun --nproc-per-node GPUS")
        return 1
    if requested != "auto":
        return int(requested)
    ranks_here = max(1, int(os.environ.get("LOCAL_WORLD_SIZE", "1")))
    return max(1, physical_cores() // ranks_here)


# Memory ---------------------------------------------------------------------------------------------------
def peak_rss_bytes() -> int:
    """This process's peak resident memory (``VmHWM``; for a forked worker it includes the pages it shares
    with the parent, e.g. the weights); 0 where ``/proc`` cannot tell."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return 0


@contextmanager
def torch_threads(count: int) -> Iterator[None]:
    """Sets torch's intra-op threads for the block, then restores them."""
    previous = torch.get_num_threads()
    torch.set_num_threads(count)
    try:
        yield
    finally:
        torch.set_num_threads(previous)


# Messages -------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class ViewTask:
    """One reference view's work, as plain arrays (pickled through the queue, no shared storage).

    ``images[i]`` is view ``view_ids[i]``'s network input ``(3, H, W)``; only the reference's colours travel.
    """

    view_ids: tuple[int, ...]
    images: tuple[np.ndarray, ...]
    cameras: tuple[Camera, ...]
    colors: np.ndarray
    depth_values: np.ndarray

    @classmethod
    def from_views(cls, views: Sequence[PreparedView], depth_values: np.ndarray) -> "ViewTask":
        return cls(tuple(v.view_id for v in views), tuple(v.image.numpy() for v in views),
                   tuple(v.camera for v in views), views[0].colors, np.asarray(depth_values))

    @property
    def ref_id(self) -> int:
        return self.view_ids[0]

    def views(self) -> list[PreparedView]:
        """The prepared views again (the reference carries the colours)."""
        empty = np.zeros((0, 0, 3), np.uint8)
        return [PreparedView(view_id, torch.from_numpy(image), camera, self.colors if index == 0 else empty)
                for index, (view_id, image, camera) in enumerate(zip(self.view_ids, self.images, self.cameras))]


@dataclass(frozen=True)
class WorkerMessage:
    """From a worker to the parent about a view (start, done, error) or itself (exit, with its peak memory)."""

    kind: Literal["start", "done", "error", "exit"]
    worker: int
    view_id: int = -1
    seconds: float = 0.0
    text: str = ""
    peak_bytes: int = 0


def describe_error(error: BaseException) -> str:
    """One line for an error: the message of an :class:`AarmvsError`, else its type and message."""
    text = str(error) if isinstance(error, AarmvsError) else f"{type(error).__name__}: {error}"
    return " ".join(text.split()) or type(error).__name__


# The worker -------------------------------------------------------------------------------------------------
class _Stopped(SystemExit):
    """Raised in a worker by SIGTERM: unwinds (removing temporary files) and exits quietly."""


def _stop(signum, frame) -> None:
    raise _Stopped(128 + signum)


def _die_with_parent() -> None:
    """Asks Linux to SIGTERM this worker when the parent dies (no orphan keeps computing)."""
    try:
        import ctypes

        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _worker_main(index: int, predictor: DepthPredictor, cache_bytes: int, compute_view: ViewComputer,
                 tasks: multiprocessing.queues.Queue, results: multiprocessing.queues.Queue) -> None:
    """Takes tasks until the ``None`` sentinel; reports each view, the first error, and its peak memory."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C reaches the parent, which stops every worker
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})  # blocked by the parent while forking
    signal.signal(signal.SIGTERM, _stop)
    _die_with_parent()
    torch.set_num_threads(1)
    predictor.cache = FeatureCache(cache_bytes)
    view_id = -1  # none yet
    try:
        while (task := tasks.get()) is not None:
            view_id = task.ref_id
            results.put(WorkerMessage("start", index, view_id))
            start = time.perf_counter()
            compute_view(predictor, task.views(), task.depth_values)
            results.put(WorkerMessage("done", index, view_id, seconds=time.perf_counter() - start))
            view_id = -1
    except Exception as error:  # noqa: BLE001 - reported to the parent, which ends the run
        results.put(WorkerMessage("error", index, view_id, text=describe_error(error)))
    finally:
        results.put(WorkerMessage("exit", index, peak_bytes=peak_rss_bytes()))


# The parent ------------------------------------------------------------------------------------------------
@dataclass
class WorkerRun:
    """What the workers did: ``(view id, seconds)`` per finished view and each worker's peak memory."""

    finished: list[tuple[int, float]]
    peak_bytes: list[int]


class WorkerPool:
    """Forked single-threaded workers, each fed one task at a time through its own queue; a context
    manager that always stops them. ``current`` maps each worker to the view it holds."""

    def __init__(self, count: int, predictor: DepthPredictor, cache_bytes: int, compute_view: ViewComputer) -> None:
        context = multiprocessing.get_context("fork")  # the weights are shared, nothing is pickled
        if predictor.device.type == "cpu":  # load (or compile) the CPU kernels once: the forked workers share them
            predictor.warm_up()
        self.tasks = [context.Queue() for _ in range(count)]
        self.results = context.Queue()
        self.current: dict[int, int] = {}
        self.processes = [
            context.Process(target=_worker_main, name=f"aarmvs-depth-{index}", daemon=True,
                            args=(index, predictor, cache_bytes, compute_view, self.tasks[index], self.results))
            for index in range(count)
        ]
        try:
            # Ctrl-C is held back while forking: a worker ignores it from its first instruction on.
            held = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
            try:
                for process in self.processes:
                    process.start()
            finally:
                signal.pthread_sigmask(signal.SIG_SETMASK, held)  # a Ctrl-C meanwhile is raised here
        except BaseException:
            self.close()
            raise

    def receive(self) -> WorkerMessage:
        """The next message; raises :class:`AarmvsError` naming the view when a worker died without one."""
        while True:
            try:
                message = self.results.get(timeout=POLL_SECONDS)
            except queue.Empty:
                self._check_alive()
                continue
            if message.kind == "start":
                self.current[message.worker] = message.view_id
            elif message.kind == "done":
                self.current.pop(message.worker, None)
            elif message.kind == "error":
                raise AarmvsError(f"{self._where(message.worker, message.view_id)}{message.text}")
            return message

    def _where(self, worker: int, view_id: int | None) -> str:
        """``"view 12: "`` when the worker was computing a view, else ``"depth worker 1: "``."""
        return f"view {view_id}: " if view_id is not None and view_id >= 0 else f"depth worker {worker}: "

    def _check_alive(self) -> None:
        for index, process in enumerate(self.processes):
            code = process.exitcode
            if code not in (None, 0):
                hint = " (killed: out of memory?)" if code == -signal.SIGKILL else ""
                raise AarmvsError(f"{self._where(index, self.current.get(index))}"
                                  f"the worker process ended unexpectedly with exit code {code}{hint}")

    def close(self) -> None:
        """Stops workers still running (SIGTERM, then SIGKILL after a grace period) and waits for all."""
        started = [process for process in self.processes if process.pid is not None]
        for process in started:
            if process.is_alive():
                process.terminate()
        deadline = time.monotonic() + STOP_GRACE_SECONDS
        for process in started:
            process.join(max(0.0, deadline - time.monotonic()))
            if process.is_alive():
                process.kill()
                process.join()
        for tasks in self.tasks:
            tasks.cancel_join_thread()  # tasks nobody will read must not keep the parent waiting
            tasks.close()
        self.results.close()

    def __enter__(self) -> "WorkerPool":
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()


def run_in_workers(scene: Scene, plan: ViewPlan, predictor: DepthPredictor, compute_view: ViewComputer, workers: int,
                   feature_cache_mb: int, prepare_options: PrepareOptions, show_progress: bool = True) -> WorkerRun:
    """Computes the views of ``plan`` in ``workers`` processes; ``compute_view(predictor, views, depth_values)``
    computes and writes one view (it runs in the workers)."""
    todo, sets, hypotheses = plan.ids, plan.sets, plan.hypotheses
    finished: list[tuple[int, float]] = []
    peaks: list[int] = []
    cache_bytes = feature_cache_mb * 2**20 // workers
    schedule = Schedule(todo, sets, workers)
    with torch_threads(1), WorkerPool(workers, predictor, cache_bytes, compute_view) as pool:
        # The loader's thread starts only now, after the fork; it keeps the views of the tasks in flight
        # and of each worker's likely next task.
        with ViewLoader(scene, prepare_options, keep=2 * workers * max(map(len, sets.values()))) as loader:
            for worker in range(min(workers, len(todo))):
                loader.prefetch(sets[schedule.peek(worker)])
            bar = progress_counter(len(todo), "depth maps", show_progress)
            idle, exited = list(range(workers)), 0
            try:
                while exited < workers:
                    for worker in idle:
                        if not schedule.remaining:
                            pool.tasks[worker].put(None)
                            continue
                        ref_id = schedule.take(worker)
                        views = [loader.get(view_id) for view_id in sets[ref_id]]
                        pool.tasks[worker].put(ViewTask.from_views(views, hypotheses[ref_id]))
                        pool.current[worker] = ref_id  # named if the worker dies before it starts
                        if schedule.remaining:
                            loader.prefetch(sets[schedule.peek(worker)])
                    idle = []
                    message = pool.receive()
                    if message.kind == "done":
                        finished.append((message.view_id, message.seconds))
                        bar.update(1)
                        idle = [message.worker]
                    elif message.kind == "exit":
                        exited += 1
                        peaks.append(message.peak_bytes)
            except BaseException:
                pool.close()  # a Ctrl-C or an error stops the workers first, before the loader's view finishes
                raise
            finally:
                bar.close()
    return WorkerRun(finished, peaks)


# Which worker computes which view ------------------------------------------------------------------------
class Schedule:
    """Which reference each worker computes next: evenly spaced starts, then the most shared views.

    ``take(worker)`` removes and returns that worker's next reference; ``peek(worker)`` names it
    without taking it. Worker ``k`` of ``n`` starts at position ``k * len(todo) // n``.
    """

    def __init__(self, todo: Sequence[int], sets: dict[int, list[int]], workers: int) -> None:
        self.remaining = list(todo)
        self._sets = sets
        self._position = {ref_id: index for index, ref_id in enumerate(todo)}
        self._after = [index * len(todo) // workers - 1 for index in range(workers)]
        self._recent: list[list[int]] = [[] for _ in range(workers)]

    def peek(self, worker: int) -> int:
        return choose_task(self.remaining, self._sets, self._recent[worker], self._after[worker], self._position)

    def take(self, worker: int) -> int:
        ref_id = self.peek(worker)
        self.remaining.remove(ref_id)
        self._after[worker] = self._position[ref_id]
        self._recent[worker] = [*self._recent[worker][-1:], ref_id]  # its last two tasks
        return ref_id


def choose_task(remaining: Sequence[int], sets: dict[int, list[int]], recent: Sequence[int], after: int,
                position: dict[int, int]) -> int:
    """The reference of ``remaining`` that shares most views with the view sets of the ``recent``
    references (a worker's last tasks); ties go to the first one after position ``after`` of the run's
    order (``position``), wrapping around."""
    cached = {view_id for ref_id in recent for view_id in sets[ref_id]}

    def preference(ref_id: int) -> tuple[int, int]:
        return -len(cached.intersection(sets[ref_id])), (position[ref_id] - after - 1) % len(position)

    return min(remaining, key=preference)
