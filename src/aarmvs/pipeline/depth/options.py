"""The options of the depth stage: image preparation and the network's sweep.

Kept apart from the stage's code (and from torch) so that the command line can build its flags,
and answer ``--help``, without loading the network.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field, fields, replace
from typing import Any, Literal, get_args, get_type_hints

from aarmvs.errors import AarmvsError
from aarmvs.geometry.conventions import ResizeConvention
from aarmvs.limits import MAX_IMAGE_SIDE, MAX_NUM_DEPTHS, MAX_NUM_VIEWS
from aarmvs.pipeline.depth.sweep import DTU_SPAN_INTERVALS, SweepSettings
from aarmvs.model.network_config import Refinement

FitMode = Literal["crop", "pad"]
DType = Literal["auto", "fp32", "bf16"]
Kernels = Literal["auto", "numba", "eager"]
Workers = int | Literal["auto"]
# Device names, turned into torch devices by aarmvs.device.resolve_device.
DEVICE_NAME = re.compile(r"auto|cpu|cuda(:\d+)?")


@dataclass
class PrepareOptions:
    """How images become network inputs."""

    max_size: tuple[int, int] = (800, 600)
    """The input is resized by one scale to fit in WxH."""
    fit: FitMode = "crop"
    """Centre-crop the resized image to a multiple of 8, or pad it with zeros to WxH (which must then
    be a multiple of 8)."""
    resize_convention: ResizeConvention = "mvsnet"
    """Intrinsics on resize: ``mvsnet`` scales fx, fy, cx, cy by s (the authors; the released weights),
    ``exact`` maps u -> s(u+0.5)-0.5."""
    multiple: int = 8
    """The network needs sizes divisible by this (two stride-2 stages and a 3-level U-Net)."""
    upscale: bool = False
    """Enlarge images smaller than the max size to fit it (off: a scale of at most 1)."""

    def validate(self) -> PrepareOptions:
        """These options, checked; raises :class:`AarmvsError` for impossible settings."""
        width, height = self.max_size
        if max(width, height) > MAX_IMAGE_SIDE:
            raise AarmvsError(f"max size {width}x{height} exceeds the largest side accepted, {MAX_IMAGE_SIDE}")
        if self.multiple <= 0:
            raise AarmvsError(f"size multiple must be positive, got {self.multiple}")
        if width < self.multiple or height < self.multiple:
            raise AarmvsError(f"max size {width}x{height} is smaller than the network minimum {self.multiple}")
        if self.fit not in ("crop", "pad"):
            raise AarmvsError(f"fit must be 'crop' or 'pad', got {self.fit!r}")
        if self.fit == "pad" and (width % self.multiple or height % self.multiple):
            raise AarmvsError(f"padded size {width}x{height} must be a multiple of {self.multiple}")
        if self.resize_convention not in ("exact", "mvsnet"):
            raise AarmvsError(f"resize convention must be 'exact' or 'mvsnet', got {self.resize_convention!r}")
        return self


#: The :class:`PrepareOptions` fields that are depth settings (``multiple`` is the network's, fixed).
PREPARE_VALUES = ("max_size", "fit", "resize_convention", "upscale")


def parse_workers(value: int | str) -> Workers:
    """``"auto"`` or a positive worker count (an int or its digits); raises :class:`AarmvsError` otherwise."""
    if value == "auto":
        return value
    try:
        count = int(value)
    except (TypeError, ValueError):
        count = 0
    if count < 1 or (isinstance(value, float) and value != count):
        raise AarmvsError(f"--workers must be 'auto' or a positive number, got {value!r}")
    return count


@dataclass
class DepthOptions:
    """Everything that decides the depth maps (saved in ``settings.json``)."""

    weights: str = "dtu"
    """Released weights ``dtu`` or ``blended``, or a checkpoint path."""
    num_views: int = 5
    """Views per reference: the reference and the first N-1 sources of pair.txt."""
    num_depths: int = 192
    """Depth hypotheses D, spread over the sweep's depth range (``aarmvs.pipeline.depth.sweep``)."""
    interval_scale: float | None = None
    """Step depth_interval x this from depth_min (the range then follows D); unset: D hypotheses over
    the scene's depth range."""
    depth_min: float | None = None
    """Near end of every view's sweep; unset: the cam files'."""
    depth_max: float | None = None
    """Far end of every view's sweep; unset: the scene's."""
    inverse_depth: bool | None = None
    """Hypotheses uniform in inverse depth, or in depth; unset: inverse when the far end is at least 3x
    the near end."""
    span_intervals: float = DTU_SPAN_INTERVALS
    """For cam files without a far end (DTU's ``425.0 2.5``), the sweep spans this many intervals:
    0.4 x 511, what the authors' D=512 x 0.4 covers (425-936 mm on DTU)."""
    prepare: PrepareOptions = field(default_factory=PrepareOptions)
    """How images become network inputs (their flags are their own field names: ``--max-size``, ...)."""
    ref_views: list[int] | None = None
    """Reference views to compute, e.g. 0,24 or 0-9; unset: every view of pair.txt."""
    dtype: DType = "auto"
    """Network precision: auto (bf16 on CPUs with AMX-BF16, where it is about 2x faster and the fused
    F-score matches fp32's; fp32 elsewhere), fp32 (the authors' precision), or bf16 autocast."""
    device: str = "auto"
    """Where the network runs: auto (CUDA when available), cpu, cuda or cuda:N."""
    feature_cache_mb: int = 2048
    """Memory for per-image features reused across reference views (0 disables the cache); split evenly
    between the workers."""
    workers: Workers = "auto"
    """Processes computing whole reference views at once, one torch thread each: auto = one per physical
    CPU core (one per GPU on CUDA), or a number; 1 computes in-line with torch's threads. Any number
    of workers writes the same bytes as one."""
    kernels: Kernels = "auto"
    """The CPU engine's element-wise work: auto (compiled with numba when it imports), numba, or eager
    tensor operations (equal within float32 rounding)."""
    colormap: str = "viridis"
    """Matplotlib colormap of the depth previews."""
    refine: Refinement = "parabola"
    """Sub-hypothesis depth from the winner's neighbours: parabola (a parabola through their
    log-probabilities; measured the most accurate, docs/pipeline.md), window (their expectation), or
    none (the authors' winner-take-all)."""

    def validate(self) -> DepthOptions:
        """These options, checked; raises :class:`AarmvsError` for impossible settings."""
        if self.num_views < 2:
            raise AarmvsError(f"--num-views must be at least 2 (a reference and a source), got {self.num_views}")
        if self.num_views > MAX_NUM_VIEWS:
            raise AarmvsError(f"--num-views must be at most {MAX_NUM_VIEWS}, got {self.num_views}")
        if self.num_depths < 2:
            raise AarmvsError(f"--num-depths must be at least 2, got {self.num_depths}")
        if self.num_depths > MAX_NUM_DEPTHS:
            raise AarmvsError(f"--num-depths must be at most {MAX_NUM_DEPTHS}, got {self.num_depths}")
        if self.ref_views is not None and (not self.ref_views or min(self.ref_views) < 0):
            raise AarmvsError(f"--ref-views must name view ids >= 0, got {self.ref_views}")
        self.sweep().validate()
        if self.dtype not in get_args(DType):
            raise AarmvsError(f"--dtype must be one of {', '.join(get_args(DType))}, got {self.dtype!r}")
        if not DEVICE_NAME.fullmatch(str(self.device)):
            raise AarmvsError(f"--device must be auto, cpu, cuda or cuda:N, got {self.device!r}")
        if self.kernels not in get_args(Kernels):
            raise AarmvsError(f"--kernels must be one of {', '.join(get_args(Kernels))}, got {self.kernels!r}")
        if self.refine not in get_args(Refinement):
            raise AarmvsError(f"--refine must be one of {', '.join(get_args(Refinement))}, got {self.refine!r}")
        if self.feature_cache_mb < 0:
            raise AarmvsError(f"--feature-cache-mb must not be negative, got {self.feature_cache_mb}")
        parse_workers(self.workers)
        self.prepare.validate()
        return self

    def sweep(self) -> SweepSettings:
        """The part that decides the hypotheses."""
        return SweepSettings.of(self)

    # One flat form of the values (flags, presets, config files and settings.json): every field by its
    # name, the image preparation's fields (except the fixed ``multiple``) among them.
    @classmethod
    def value_names(cls) -> tuple[str, ...]:
        """The names :meth:`from_values` and :meth:`replaced` take."""
        own = tuple(f.name for f in fields(cls) if f.name != "prepare")
        return own + PREPARE_VALUES

    @classmethod
    def value_types(cls) -> dict[str, Any]:
        """The type of each of :meth:`value_names` (to decode settings files)."""
        own, prepare = get_type_hints(cls), get_type_hints(PrepareOptions)
        return {name: prepare[name] if name in PREPARE_VALUES else own[name] for name in cls.value_names()}

    @classmethod
    def from_values(cls, values: Mapping[str, Any]) -> DepthOptions:
        """Options from flat values (missing ones keep their defaults)."""
        return cls().replaced(**values)

    def values(self) -> dict[str, Any]:
        """The flat values, by :meth:`value_names`."""
        prepare = self.prepare
        return {name: getattr(prepare if name in PREPARE_VALUES else self, name) for name in self.value_names()}

    def replaced(self, **changes: Any) -> DepthOptions:
        """A copy with the flat values ``changes`` replaced; raises :class:`AarmvsError` for unknown names."""
        unknown = sorted(set(changes) - set(self.value_names()))
        if unknown:
            raise AarmvsError(f"unknown depth setting(s): {', '.join(unknown)}")
        prepare = {name: value for name, value in changes.items() if name in PREPARE_VALUES}
        own = {name: value for name, value in changes.items() if name not in PREPARE_VALUES}
        if "max_size" in prepare:
            prepare["max_size"] = tuple(prepare["max_size"])
        return replace(self, prepare=replace(self.prepare, **prepare), **own)

    def network_dtype(self, device=None) -> str:
        """``fp32`` or ``bf16``: :attr:`dtype` with ``auto`` resolved for ``device`` (a ``torch.device``;
        default: :attr:`device`) on this machine. The one place ``auto`` is resolved."""
        from aarmvs.device import resolve_device
        from aarmvs.pipeline.depth.precision import network_dtype

        return network_dtype(self.dtype, device if device is not None else resolve_device(self.device))

    def fingerprint(self) -> dict:
        """The settings a finished depth map depends on (device, kernels and caching change at most the
        last bits; ``dtype`` as resolved)."""
        values = asdict(self)
        values["dtype"] = self.network_dtype()
        for key in ("ref_views", "device", "kernels", "feature_cache_mb", "colormap", "workers", "prepare"):
            values.pop(key)
        prepare = self.prepare
        values.update(max_size=list(prepare.max_size), fit=prepare.fit, resize_convention=prepare.resize_convention)
        if prepare.upscale:  # absent when off: the settings of earlier runs (without it) stay resumable
            values["upscale"] = True
        return values
