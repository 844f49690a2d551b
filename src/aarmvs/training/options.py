"""Training options: one dataclass with the paper's defaults, a ``validate()``, and JSON/TOML loading.

Precedence (lowest first): the defaults below, a config file (``.json`` or ``.toml``, flat keys or
the sections ``[data]``, ``[optim]``, ``[run]``, ``[network]`` whose keys are merged), command-line flags.
"""

from __future__ import annotations

import dataclasses
import json
import math
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args

from aarmvs.errors import AarmvsError, file_error
from aarmvs.geometry.conventions import ResizeConvention
from aarmvs.io.atomic import atomic_write_text
from aarmvs.io.decode import decode_fields
from aarmvs.io.tables import read_table_file
from aarmvs.limits import MAX_IMAGE_SIDE, MAX_NUM_DEPTHS, MAX_NUM_VIEWS

Layout = Literal["dtu", "blended", "scene", "synthetic"]
Hypotheses = Literal["auto", "linear", "inverse"]
Schedule = Literal["exponential", "cosine"]
Precision = Literal["fp32", "bf16", "fp16"]
NetworkLayout = Literal["v2", "paper"]
LAYOUTS, HYPOTHESES, SCHEDULES, PRECISIONS, CONVENTIONS, NETWORK_LAYOUTS = (
    get_args(choice) for choice in (Layout, Hypotheses, Schedule, Precision, ResizeConvention, NetworkLayout))


@dataclass
class TrainConfig:
    """Every option of ``aarmvs train``; the defaults are the paper's DTU setting (Sec. 4.2)."""

    # Data ------------------------------------------------------------------------------------
    layout: Layout = "dtu"
    """dtu (MVSNet-preprocessed DTU, or a flat folder of its files), blended (BlendedMVS),
    scene (an MVSNet-layout scene with gt/depth), synthetic (generated scenes)."""
    root: str | None = None
    """Training data folder (for synthetic: the cache folder the scenes are written to)."""
    train_list: str | None = None
    """Scans/scenes to train on: a list file or comma-separated names; None = the standard DTU
    training split (79 scans) or every scene under root."""
    val_root: str | None = None
    """Validation data folder; None = root."""
    val_list: str | None = None
    """Scans/scenes to validate on; None = the standard DTU validation split (18 scans), or the
    training scenes for the other layouts."""
    num_views: int = 7
    """N: the reference view plus N-1 source views."""
    num_depths: int = 192
    """D: depth hypotheses."""
    max_size: tuple[int, int] = (160, 128)
    """Network input size, width x height (the paper trains at 160x128, the ground-truth resolution)."""
    depth_min: float | None = None
    """First hypothesis; None = from the cam files."""
    depth_max: float | None = None
    """Last hypothesis; None = 935 mm on DTU (the paper), the cam file's depth_max elsewhere, or
    depth_min + interval * (D - 1)."""
    hypotheses: Hypotheses = "auto"
    """linear or inverse depth sampling; auto = linear on DTU, inverse on BlendedMVS."""
    lightings: list[int] | None = None
    """DTU lighting indices (0-6) for training; None = all 7, as the paper's 27097 samples."""
    val_lightings: list[int] | None = field(default_factory=lambda: [3])
    """DTU lighting indices for validation (the authors use 3); None = all."""
    reversed_copies: bool = False
    """Also train on every sample with the hypotheses in reverse order (the authors' option)."""
    resize_convention: ResizeConvention = "mvsnet"
    """How cameras follow an image resize: mvsnet (u -> s*u, as the released weights expect) or exact."""
    synthetic_scenes: int = 4
    """synthetic layout: how many scenes to generate."""
    synthetic_views: int = 7
    """synthetic layout: views per scene."""
    synthetic_size: list[int] = field(default_factory=lambda: [160, 128])
    """synthetic layout: rendered image size (width, height)."""
    val_max_samples: int | None = None
    """Validate on at most this many samples (evenly spread); None = all."""

    # Network ---------------------------------------------------------------------------------
    init: str | None = None
    """Start from weights: dtu, blended (released) or a path (model.safetensors or a checkpoint
    folder); None = random initialisation."""
    network_layout: NetworkLayout = "v2"
    """Network layout for a fresh network: v2 (the released weights) or paper."""
    intra_view_aa: bool = True
    """Use the intra-view adaptive aggregation (deformable) module."""
    inter_view_aa: bool = True
    """Use the inter-view adaptive aggregation module."""
    checkpoint_chunk: int = 0
    """Gradient checkpointing over chunks of this many hypotheses (0 = off)."""

    # Optimisation ----------------------------------------------------------------------------
    epochs: int = 6
    """Training epochs (the authors' script default)."""
    lr: float = 1e-3
    """Initial Adam learning rate (the paper)."""
    schedule: Schedule = "exponential"
    """exponential (x lr_gamma per epoch, the paper) or cosine (the authors' code, to lr_min)."""
    lr_gamma: float = 0.9
    """Per-epoch decay of the exponential schedule."""
    lr_min: float = 2e-6
    """Final learning rate of the cosine schedule."""
    weight_decay: float = 0.0
    """Adam weight decay."""
    batch_size: int = 4
    """Samples per step and process (the authors used 12 over several GPUs)."""
    grad_clip: float = 0.0
    """Clip the gradient norm to this value (0 = off)."""
    dtype: Precision = "fp32"
    """fp32, bf16 (CPU or CUDA autocast) or fp16 (CUDA autocast with loss scaling)."""
    seed: int = 1
    """Seed of initialisation and data order."""
    deterministic: bool = False
    """Bit-repeatable runs: torch's deterministic algorithms (cuDNN without autotuning, a fixed
    cuBLAS workspace) and one CPU thread per process; slower. See docs/training.md."""

    # Run -------------------------------------------------------------------------------------
    out_dir: str = "runs/train"
    """Checkpoints, logs, CSV and plots go here."""
    device: str = "auto"
    """auto (the local CUDA device, else CPU), cpu, cuda, cuda:N."""
    num_workers: int = 2
    """Data-loading worker processes."""
    max_steps: int | None = None
    """Stop (with a checkpoint) after this many optimiser steps in total; None = run all epochs."""
    steps_per_epoch: int | None = None
    """Cap the steps of each epoch; None = one pass over the data."""
    log_every: int = 20
    """Write the training loss to train.csv (and TensorBoard) every this many steps."""
    validation: bool = True
    """Validate after every epoch."""
    validate_first: bool = False
    """Also validate before the first step (epoch 0: the starting point of a fine-tuning)."""
    val_thresholds: list[float] = field(default_factory=lambda: [2.0, 4.0, 8.0])
    """Report the share of pixels within these absolute depth errors (scene units: mm on DTU)."""
    progress: bool = True
    """Show progress bars."""
    resume: str | None = None
    """Resume from a checkpoint folder, or 'latest' (out_dir/checkpoints/latest)."""

    def validate(self) -> TrainConfig:
        """These options, checked; raises AarmvsError naming the first bad option."""
        for item in dataclasses.fields(self):
            value = getattr(self, item.name)
            values = value if isinstance(value, list) else [value]
            if any(isinstance(v, float) and not math.isfinite(v) for v in values):
                raise AarmvsError(f"train: {item.name} must be a finite number, got {value}")
        _choice("layout", self.layout, LAYOUTS)
        _choice("hypotheses", self.hypotheses, HYPOTHESES)
        _choice("schedule", self.schedule, SCHEDULES)
        _choice("dtype", self.dtype, PRECISIONS)
        _choice("resize_convention", self.resize_convention, CONVENTIONS)
        _choice("network_layout", self.network_layout, NETWORK_LAYOUTS)
        if self.layout != "synthetic" and not self.root:
            raise AarmvsError(f"train: --root is required for layout {self.layout!r}")
        if len(self.max_size) != 2 or min(self.max_size) < 1:
            raise AarmvsError(f"train: max_size must be (width, height) >= 1, got {self.max_size}")
        for name in ("num_views", "num_depths", "epochs", "batch_size", "log_every",
                     "synthetic_scenes", "synthetic_views"):
            if getattr(self, name) < 1:
                raise AarmvsError(f"train: {name} must be >= 1, got {getattr(self, name)}")
        if self.num_views < 2:
            raise AarmvsError(f"train: num_views must be >= 2 (a reference and a source), got {self.num_views}")
        if self.num_depths < 2:
            raise AarmvsError(f"train: num_depths must be >= 2, got {self.num_depths}")
        for name, largest in (("num_views", MAX_NUM_VIEWS), ("num_depths", MAX_NUM_DEPTHS),
                              ("synthetic_views", MAX_NUM_VIEWS)):
            if getattr(self, name) > largest:
                raise AarmvsError(f"train: {name} must be at most {largest}, got {getattr(self, name)}")
        if max(self.max_size) > MAX_IMAGE_SIDE:
            raise AarmvsError(f"train: max_size sides must be at most {MAX_IMAGE_SIDE}, got {list(self.max_size)}")
        if self.lr <= 0 or not 0 < self.lr_gamma <= 1 or self.lr_min < 0:
            raise AarmvsError("train: need lr > 0, 0 < lr_gamma <= 1 and lr_min >= 0")
        if self.grad_clip < 0 or self.weight_decay < 0 or self.checkpoint_chunk < 0 or self.num_workers < 0:
            raise AarmvsError("train: grad_clip, weight_decay, checkpoint_chunk, num_workers must be >= 0")
        if self.depth_min is not None and self.depth_max is not None and self.depth_max <= self.depth_min:
            raise AarmvsError(f"train: depth_max {self.depth_max} must exceed depth_min {self.depth_min}")
        for name in ("lightings", "val_lightings"):
            values = getattr(self, name)
            if values is not None and (not values or any(not 0 <= v <= 6 for v in values)):
                raise AarmvsError(f"train: {name} must be DTU lighting indices 0-6, got {values}")
        if len(self.synthetic_size) != 2 or min(self.synthetic_size) < 8:
            raise AarmvsError(f"train: synthetic_size must be [width, height] >= 8, got {self.synthetic_size}")
        for name in ("max_steps", "steps_per_epoch", "val_max_samples"):
            value = getattr(self, name)
            if value is not None and value < 1:
                raise AarmvsError(f"train: {name} must be >= 1 or unset, got {value}")
        if not self.val_thresholds or min(self.val_thresholds) <= 0:
            raise AarmvsError(f"train: val_thresholds must be positive, got {self.val_thresholds}")
        return self

    # Conversion ------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict."""
        return dataclasses.asdict(self)

    def updated(self, values: dict[str, Any]) -> "TrainConfig":
        """A copy with ``values`` set (deprecated names renamed, see :func:`renamed_options`); unknown keys
        raise AarmvsError."""
        values = renamed_options(values, (self.max_size[0], self.max_size[1]))
        if "max_size" in values:
            values["max_size"] = tuple(values["max_size"])
        known = {f.name for f in dataclasses.fields(self)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise AarmvsError(f"train: unknown option(s) {', '.join(unknown)}")
        return dataclasses.replace(self, **values)


#: Option names of earlier releases -> today's (those of ``aarmvs depth``); read with a note, for one release.
DEPRECATED_NAMES = {"views": "num_views", "num_depth": "num_depths", "precision": "dtype"}
#: Earlier releases' two size options, now ``max_size`` (width, height).
DEPRECATED_SIZE_NAMES = ("width", "height")


def renamed_options(values: dict[str, Any], size: tuple[int, int]) -> dict[str, Any]:
    """``values`` with the deprecated names of :data:`DEPRECATED_NAMES` and ``width``/``height`` (which
    change ``size``, the current width and height) under today's names; one line on stderr names them."""
    old = [name for name in (*DEPRECATED_NAMES, *DEPRECATED_SIZE_NAMES) if name in values]
    if not old:
        return values
    renamed = {DEPRECATED_NAMES.get(key, key): value for key, value in values.items()
               if key not in DEPRECATED_SIZE_NAMES and DEPRECATED_NAMES.get(key) not in values}
    if any(name in values for name in DEPRECATED_SIZE_NAMES) and "max_size" not in values:
        width, height = renamed.get("max_size", size)
        renamed["max_size"] = (int(values.get("width", width)), int(values.get("height", height)))
    new = list(dict.fromkeys(DEPRECATED_NAMES.get(name, "max_size") for name in old))
    print(f"note: train: {', '.join(old)} (--{', --'.join(name.replace('_', '-') for name in old)}) are deprecated "
          f"names of {', '.join(new)} (--{', --'.join(name.replace('_', '-') for name in new)}) and go in the next "
          "release", file=sys.stderr)
    return renamed


def _choice(name: str, value: str, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise AarmvsError(f"train: {name} must be one of {', '.join(choices)}, got {value!r}")


def read_config_file(path: str | Path) -> dict[str, Any]:
    """The option values in a JSON or TOML file, sections flattened, deprecated names renamed, each of its
    field's type."""
    data = read_table_file(path)
    flat: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, dict):
            flat.update(value)
        else:
            flat[key] = value
    return decode_fields(renamed_options(flat, TrainConfig().max_size), TrainConfig, path)


def load_config(path: str | Path | None = None, overrides: dict[str, Any] | None = None) -> TrainConfig:
    """Defaults, then the file at ``path`` (if any), then ``overrides`` (checked when the training starts)."""
    config = TrainConfig()
    if path is not None:
        values = read_config_file(path)  # its errors name the file and the field
        try:
            config = config.updated(values)
        except AarmvsError as error:
            raise file_error(path, str(error)) from None
    return config.updated(overrides or {})


def save_config(config: TrainConfig, path: str | Path) -> None:
    """Writes the config as JSON (atomically)."""
    atomic_write_text(path, json.dumps(config.to_dict(), indent=2) + "\n")
