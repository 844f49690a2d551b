"""What a run is about to do, said before the depth stage, and what looked wrong, said after fusion.

The plan is one line: views, input size, N, D and the sweep, dtype, device, workers and an estimated
time. A stage that nominal costs per pixel put under :data:`PROBE_MIN_SECONDS` is estimated from them
(the line says so); otherwise the estimate comes from a probe on the first pending reference view, run
as one worker runs (one torch thread when several CPU workers share the cores), and is divided by the
workers: its N images are prepared and their features extracted, then the cost-volume part runs (after a
warm-up) with 1 and with 5 hypotheses. With ``p`` (prepare + features) seconds per image, ``f`` fixed
seconds per view and ``h`` seconds per hypothesis, the depth stage takes about
``images * p + views * (f + D * h)``, ``images`` the distinct images the pending views use.

After fusion (:func:`fusion_warnings`): a cloud that keeps under 1 % of the depth-map pixels, or a
view whose depth map lies mostly at the first or last hypothesis (the scene is then outside the
sweep), gives a warning that names the likely cause and the flag that fixes it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch

from aarmvs.model.engines.compiled import resolve_kernels
from aarmvs.model.engines.kernel_cache import cache_folder, will_compile
from aarmvs.model.engines.kernel_compile import default_processes, expected_seconds
from aarmvs.pipeline.depth.options import DepthOptions
from aarmvs.pipeline.depth.predictor import DepthPredictor
from aarmvs.pipeline.depth.prepare import ViewLoader, plan_geometry
from aarmvs.pipeline.depth.sweep import sweep_range, uses_inverse_depth
from aarmvs.pipeline.depth.views import ViewPlan
from aarmvs.pipeline.depth.workers import resolved_workers, torch_threads
from aarmvs.progress import format_seconds, log

#: A cloud with fewer points than this share of all depth-map pixels is called poor.
POOR_CLOUD_SHARE = 0.01
#: Hypotheses of the probe's second sweep.
PROBE_DEPTHS = 5
#: A view with more than this share of its pixels at the ends of its sweep is called outside.
AT_ENDS_SHARE = 0.5
#: Nominal costs, in seconds per pixel of the network input, of one hypothesis per view of a view set and of
#: one image (prepare + features): one Zen 1 core (AMD EPYC 7551), fp32, 160x128, N=5, measured 105 ms per
#: hypothesis and 0.15 s per image (``benchmarks/bench_inference.py --size 160x128 --threads 1``).
NOMINAL_HYPOTHESIS_SECONDS, NOMINAL_IMAGE_SECONDS = 1.0e-6, 7.5e-6
#: A depth stage that the nominal costs put under this many seconds is not probed: the probe (a view set's
#: features and eight hypotheses) would take a large share of it; its plan line says so.
PROBE_MIN_SECONDS = 10.0


def prepare_kernels(predictor: DepthPredictor, device: torch.device, show: bool) -> None:
    """Loads the compiled CPU kernels of the run's dtype before the probe times anything; when they are not
    cached yet (a first run with this numba and CPU) one line says that they are being compiled, about how
    long it takes and where they are kept, and one how long it took."""
    if device.type != "cpu" or resolve_kernels(predictor.settings.kernels, device) is None:
        return
    dtype = predictor.kernel_dtype
    if not will_compile(dtype):
        predictor.warm_up()
        return
    processes = default_processes()
    log(f"compiling the CPU kernels for {dtype} in {processes} process{'es' if processes > 1 else ''} (once per numba "
        f"version and CPU: about {format_seconds(expected_seconds(dtype, processes))}, cached in {cache_folder()})", show)
    start = time.perf_counter()
    predictor.warm_up()
    log(f"CPU kernels compiled in {format_seconds(time.perf_counter() - start)}", show)


def planned_workers(options, device: torch.device) -> int:
    """Worker processes of the depth stage (``aarmvs.pipeline.depth.workers``)."""
    return resolved_workers(options, device)


@dataclass(frozen=True)
class ProbeRate:
    """Measured costs of the depth stage (seconds)."""

    per_image: float  # prepare (decode, standardise, resize) and extract features
    per_view: float  # the fixed part of one sweep (refinement, outputs)
    per_hypothesis: float
    probed: bool = True  # False: the nominal costs of a short run (:func:`nominal_rate`)

    def estimate(self, images: int, views: int, num_depths: int) -> float:
        """Seconds for ``views`` sweeps of ``num_depths`` hypotheses using ``images`` distinct images."""
        return images * self.per_image + views * (self.per_view + num_depths * self.per_hypothesis)


def probe_rate(predictor: DepthPredictor, scene, view_ids: list[int], values: np.ndarray,
               options: DepthOptions) -> ProbeRate:
    """Times one view set (hypotheses ``values``): prepare + features, then sweeps of 1 and 5 hypotheses
    (see the module notes)."""
    # As in the depth stage, with the loader's thread alive: the network runs several times faster
    # on the CPU then (measured: 1.8 s instead of 12 s for one 160x120 sweep of 64 hypotheses).
    with ViewLoader(scene, options.prepare, keep=len(view_ids)) as loader:
        start = time.perf_counter()
        views = [loader.get(view_id) for view_id in view_ids]
        prepared = time.perf_counter() - start
        first = _timed(predictor, views, values[:1])  # features of every view (kept in the predictor's cache)
        _timed(predictor, views, values[:1])  # the first calls of a fresh network are slower
        one = _timed(predictor, views, values[:1])
        five = _timed(predictor, views, values[np.linspace(0, len(values) - 1, PROBE_DEPTHS).round().astype(int)])
    per_hypothesis = max((five - one) / (PROBE_DEPTHS - 1), 0.0)
    per_image = (prepared + max(first - one, 0.0)) / len(views)
    return ProbeRate(per_image, max(one - per_hypothesis, 0.0), per_hypothesis)


def nominal_rate(input_size: tuple[int, int], num_views: int) -> ProbeRate:
    """The nominal costs (:data:`NOMINAL_HYPOTHESIS_SECONDS`) at a network input of ``input_size``, N views."""
    pixels = input_size[0] * input_size[1]
    return ProbeRate(pixels * NOMINAL_IMAGE_SECONDS, 0.0, pixels * num_views * NOMINAL_HYPOTHESIS_SECONDS,
                     probed=False)


def stage_rate(predictor: DepthPredictor, scene, plan: ViewPlan, pending: list[int], options: DepthOptions,
               device: torch.device) -> ProbeRate:
    """The costs the plan line estimates from: :func:`probe_workers_rate` on the first pending view, or the
    nominal ones where they put the whole stage under :data:`PROBE_MIN_SECONDS`."""
    size = plan_geometry(*scene.views[pending[0]].camera.size, options.prepare).size
    nominal = nominal_rate(size, options.num_views)
    if nominal.estimate(distinct_images(plan, pending), len(pending), options.num_depths) < PROBE_MIN_SECONDS:
        return nominal
    return probe_workers_rate(predictor, scene, plan.sets[pending[0]], plan.hypotheses[pending[0]], options, device)


def _timed(predictor, views, values: np.ndarray) -> float:
    start = time.perf_counter()
    predictor.predict(views, values)
    return time.perf_counter() - start


@dataclass(frozen=True)
class RunPlan:
    """The depth stage about to run."""

    views: int
    pending: int
    source_size: tuple[int, int]
    input_size: tuple[int, int]
    num_views: int
    num_depths: int
    sweep: str
    dtype: str
    device: str
    workers: int
    seconds: float | None  # None: nothing to compute
    probed: bool = True  # False: estimated from the nominal costs of a short run

    def describe(self) -> str:
        """The one plan line."""
        timing = "nothing to compute" if self.seconds is None else f"about {format_seconds(self.seconds)}"
        if self.seconds is not None and not self.probed:
            timing += " (a short run: estimated, not probed)"
        resumed = f" ({self.views - self.pending} finished)" if self.pending < self.views else ""
        return (
            f"plan: {self.views} views{resumed}, input {self.input_size[0]}x{self.input_size[1]} "
            f"(from {self.source_size[0]}x{self.source_size[1]}), N={self.num_views}, D={self.num_depths} "
            f"({self.sweep}), {self.dtype}, {self.device}, {self.workers} worker(s): {timing}"
        )


def describe_sweep(scene, view_id: int, options) -> str:
    """``"linear 425-936"``: the spacing and range of one view's hypotheses."""
    settings = options.sweep()
    near, far = sweep_range(scene.views[view_id], settings)
    spacing = "inverse depth" if uses_inverse_depth(near, far, settings) else "linear"
    return f"{spacing} {near:.4g}-{far:.4g}"


def distinct_images(plan: ViewPlan, view_ids: list[int]) -> int:
    """How many different images the view sets of ``view_ids`` use."""
    return len({image for ref in view_ids for image in plan.sets[ref]})


def make_plan(scene, plan: ViewPlan, pending: list[int], options: DepthOptions, device: torch.device,
              rate: ProbeRate | None, ranks: int = 1) -> RunPlan:
    """The plan of the depth stage (``rate`` None: nothing pending; else measured as one worker runs,
    see :func:`probe_workers_rate`)."""
    ids = plan.ids
    first = scene.views[ids[0]].camera.size
    geometry = plan_geometry(*first, options.prepare)
    workers = planned_workers(options, device) * ranks
    seconds = None
    if rate is not None and pending:
        seconds = rate.estimate(distinct_images(plan, pending), len(pending),
                                options.num_depths) / workers
    return RunPlan(len(ids), len(pending), first, geometry.size, options.num_views, options.num_depths,
                   describe_sweep(scene, ids[0], options), options.network_dtype(device), str(device), workers,
                   seconds, rate is None or rate.probed)


def probe_workers_rate(predictor: DepthPredictor, scene, view_ids: list[int], values: np.ndarray,
                       options: DepthOptions, device: torch.device) -> ProbeRate:
    """:func:`probe_rate` as one worker computes: with one torch thread when several CPU workers share the
    cores (each worker has one), with the process's threads otherwise."""
    if device.type == "cpu" and planned_workers(options, device) > 1:
        with torch_threads(1):
            return probe_rate(predictor, scene, view_ids, values, options)
    return probe_rate(predictor, scene, view_ids, values, options)


# After fusion ------------------------------------------------------------------------------------------
def share_at_sweep_ends(depth: np.ndarray, near: float, far: float, num_depths: int) -> float:
    """The share of finite pixels within half a (mean) hypothesis step of the sweep's first or last depth."""
    finite = np.isfinite(depth) & (depth > 0)
    if not finite.any():
        return 1.0
    step = (far - near) / max(num_depths - 1, 1)
    values = depth[finite]
    return float(((values <= near + step / 2) | (values >= far - step / 2)).mean())


def fusion_warnings(points: int, depths: dict[int, np.ndarray], sweeps: dict[int, tuple[float, float, int]],
                    user_range: bool) -> list[str]:
    """Warnings after fusion (see the module notes).

    ``sweeps``: per view ``(near, far, D)``; ``user_range``: the user set the range
    (``--interval-scale``/``--depth-min``/``--depth-max``), which is then the likely cause.
    """
    fix = ("leave out --interval-scale/--depth-min/--depth-max" if user_range
           else "pass --depth-min and --depth-max around the scene")
    warnings = []
    outside = []
    for view_id, depth in depths.items():
        share = share_at_sweep_ends(depth, *sweeps[view_id])
        if share > AT_ENDS_SHARE:
            outside.append(view_id)
            near, far, _ = sweeps[view_id]
            warnings.append(f"warning: view {view_id}: {100 * share:.0f}% of its depth map lies at the first or last "
                            f"hypothesis ({near:.4g}-{far:.4g}), so the scene is likely outside the sweep: {fix}")
    pixels = sum(int(depth.size) for depth in depths.values())
    if pixels and points < POOR_CLOUD_SHARE * pixels:
        cause = (f"the hypotheses miss the scene in {len(outside)} of {len(depths)} views: {fix}" if outside else
                 "the views do not agree: the cameras may be wrong, or the filter too strict "
                 "(lower --confidence, raise --pixel-factor/--depth-factor), or D too small (raise --num-depths)")
        warnings.append(f"warning: the fused cloud keeps {points} points, {100 * points / pixels:.2g}% of the "
                        f"{pixels} depth-map pixels; likely cause: {cause}")
    return warnings
