"""The training loop: Adam, a per-epoch learning-rate schedule, masked cross-entropy, mixed precision,
gradient clipping, DistributedDataParallel, validation, checkpoints and exact resuming.

Outputs in ``out_dir``::

    config.json                      the options of the run
    train.csv                        step, epoch, lr, loss, train depth error, seconds (every log_every steps)
    validation.csv / validation.png  per-epoch validation (mean absolute error, share within thresholds)
    checkpoints/epoch_003/           after 3 epochs: model.safetensors + model.json (load_network / aarmvs depth)
                                      and state.json + state.safetensors (everything else needed to resume
                                      exactly; see :mod:`aarmvs.training.state`: loading it runs no code)
    checkpoints/step_000123/         written when a run stops mid-epoch (max_steps, Ctrl-C)
    checkpoints/latest               the name of the newest checkpoint folder
    checkpoints/best/                a copy of the checkpoint with the lowest validation error
    tensorboard/                     when tensorboard is installed

Exact resume: the data order of an epoch is a pure function of ``(seed, epoch)``
(:func:`aarmvs.training.sampler.epoch_order`), and the checkpoint stores the model, the
optimiser, the loss scaler, the epoch, the step within it, the global step and the torch/numpy/python
RNG states; a resumed run therefore takes the same steps as an uninterrupted one.
"""

from __future__ import annotations

import contextlib
import math
import os
import random
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import DataLoader

from aarmvs.device import resolve_device
from aarmvs.distributed import DistributedContext, close_distributed, setup_distributed
from aarmvs.errors import AarmvsError, file_error
from aarmvs.evaluation import plots
from aarmvs.model.inference import InferenceSettings
from aarmvs.io.atomic import atomic_folder, atomic_write_text
from aarmvs.io.lock import main_rank_output_lock
from aarmvs.io.manifest import check_output_folder, write_manifest
from aarmvs.io.tables import write_csv
from aarmvs.model.network_config import NetworkConfig
from aarmvs.model.loss import masked_cross_entropy
from aarmvs.model.network import AARMVSNet
from aarmvs.model.streaming import depth_at_index
from aarmvs.model.weights import load_network, load_state_strictly, read_safetensors, save_network
from aarmvs.training import sampler as dist_utils
from aarmvs.training.options import TrainConfig, save_config
from aarmvs.training.datasets import build_datasets
from aarmvs.training.memory import chunked_log_probabilities
from aarmvs.training.schedule import LearningRateSchedule
from aarmvs.training.state import STATE_JSON, TrainingStateRecord, read_state, require, write_state

STATE_FORMAT = 2
MODEL_FILE = "model.safetensors"
STATE_KEYS = ("format", "epoch", "step_in_epoch", "global_step", "optimizer", "scaler", "rng", "best", "history",
              "train_log")


# Small pieces ---------------------------------------------------------------------------------------
def autocast_context(precision: str, device: torch.device):
    """The autocast context of ``precision`` (fp16 only on CUDA)."""
    if precision == "fp32":
        return contextlib.nullcontext()
    if precision == "fp16" and device.type != "cuda":
        raise AarmvsError("train: precision fp16 needs CUDA; use bf16 on the CPU")
    dtype = torch.float16 if precision == "fp16" else torch.bfloat16
    return torch.autocast(device_type=device.type, dtype=dtype)


def rng_state() -> dict[str, Any]:
    """Every random-number generator's state."""
    state = {"torch": torch.get_rng_state(), "numpy": np.random.get_state(), "python": random.getstate()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restores :func:`rng_state`."""
    torch.set_rng_state(state["torch"])
    np.random.set_state(state["numpy"])
    random.setstate(state["python"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def make_deterministic() -> None:
    """Deterministic kernels and one CPU thread, so that two runs with one seed give the same bits
    (the cuBLAS workspace setting takes effect when CUDA is first used, so it is set before)."""
    os.environ.setdefault("CUBLAS_WORKSPACE_CONFIG", ":4096:8")
    torch.use_deterministic_algorithms(True)
    torch.backends.cudnn.benchmark = False
    torch.backends.cudnn.deterministic = True
    torch.set_num_threads(1)


def seed_everything(seed: int) -> None:
    """Seeds torch, numpy and python."""
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


@dataclass
class DepthErrorSums:
    """Sums for the depth metrics over many pixels (they add up over batches and ranks)."""

    thresholds: tuple[float, ...]
    absolute_error: float = 0.0
    pixels: float = 0.0
    within: list[float] = field(default_factory=list)

    def __post_init__(self) -> None:
        if not self.within:
            self.within = [0.0] * len(self.thresholds)

    def add(self, estimate: torch.Tensor, truth: torch.Tensor, mask: torch.Tensor) -> None:
        """Adds the masked pixels of one batch."""
        error = (estimate.float() - truth.float()).abs()[mask]
        self.absolute_error += float(error.sum())
        self.pixels += float(error.numel())
        for k, threshold in enumerate(self.thresholds):
            self.within[k] += float((error <= threshold).sum())

    def reduced(self, info: DistributedContext) -> "DepthErrorSums":
        """The sums over all ranks."""
        values = torch.tensor([self.absolute_error, self.pixels, *self.within], dtype=torch.float64)
        if info.distributed and torch.distributed.get_backend() == "nccl":
            values = values.cuda()
        values = info.all_reduce_sum(values).cpu().tolist()
        return DepthErrorSums(self.thresholds, values[0], values[1], values[2:])

    def metrics(self) -> dict[str, float]:
        """``mae`` and ``within_<t>`` (shares in [0, 1]); NaN when no pixel was valid."""
        pixels = self.pixels if self.pixels > 0 else float("nan")
        result = {"mae": self.absolute_error / pixels}
        for threshold, count in zip(self.thresholds, self.within):
            result[f"within_{threshold:g}"] = count / pixels
        return result


class TrainingForward(nn.Module):
    """The network's training forward and the loss in one module, so DDP wraps a real ``forward``."""

    def __init__(self, network: nn.Module, checkpoint_chunk: int = 0) -> None:
        super().__init__()
        self.network = network
        self.checkpoint_chunk = checkpoint_chunk

    def forward(self, images, projections, depth_values, depth, mask):
        if self.checkpoint_chunk > 0:
            log_probs = chunked_log_probabilities(self.network, images, projections, depth_values,
                                                  self.checkpoint_chunk)
        else:
            log_probs = self.network.log_probabilities(images, projections, depth_values)
        log_probs = log_probs.float()
        loss = masked_cross_entropy(log_probs, depth, mask, depth_values)
        return loss, depth_at_index(depth_values, log_probs.detach().argmax(dim=1))


# Networks and checkpoints ---------------------------------------------------------------------------
def build_network(config: TrainConfig, device: torch.device) -> nn.Module:
    """A fresh network, or the ``init`` weights (released ``dtu``/``blended``, a file or checkpoint folder)."""
    if config.init:
        spec = config.init
        if spec not in ("dtu", "blended") and Path(spec).is_dir():
            spec = str(Path(spec) / MODEL_FILE)
        return load_network(spec, device=str(device))
    network = AARMVSNet(NetworkConfig(layout=config.network_layout, intra_view_aa=config.intra_view_aa,
                                      inter_view_aa=config.inter_view_aa))
    return network.to(device)


def resolve_checkpoint(spec: str, out_dir: Path) -> Path:
    """The checkpoint folder of ``spec`` (``latest`` = the one named in ``out_dir/checkpoints/latest``)."""
    if spec == "latest":
        pointer = out_dir / "checkpoints" / "latest"
        if not pointer.is_file():
            raise file_error(pointer, "no checkpoint to resume from (no 'latest' pointer)")
        folder = pointer.parent / pointer.read_text().strip()
    else:
        folder = Path(spec)
    if not folder.is_dir():
        raise file_error(folder, "no such checkpoint folder")
    return folder


def write_checkpoint(folder: Path, network: nn.Module, state: dict[str, Any]) -> None:
    """Writes ``folder`` (model.safetensors + model.json via ``save_network``, state.json +
    state.safetensors) atomically: into a staging folder first, then swapped in."""
    with atomic_folder(folder) as staging:
        save_network(network, staging / MODEL_FILE)
        write_state(staging, state)


def load_checkpoint_state(folder: Path, network: nn.Module) -> dict[str, Any]:
    """The training state of checkpoint ``folder``, with its network weights loaded into ``network``."""
    state = read_state(folder, TrainingStateRecord)
    require(state, STATE_KEYS, folder / STATE_JSON)
    if state["format"] != STATE_FORMAT:
        raise file_error(folder / STATE_JSON, f"unknown checkpoint format {state['format']!r} (expected {STATE_FORMAT})")
    weights, _ = read_safetensors(folder / MODEL_FILE)
    load_state_strictly(network, weights, folder / MODEL_FILE)
    return state


# The trainer -------------------------------------------------------------------------------------
@dataclass
class TrainResult:
    """What a run did."""

    global_step: int
    epoch: int
    step_in_epoch: int
    last_checkpoint: Path | None
    best_checkpoint: Path | None
    history: list[dict[str, float]]
    train_log: list[dict[str, float]]


class Trainer:
    """Runs a training as configured; see the module docstring for its outputs."""

    def __init__(self, config: TrainConfig, network: nn.Module | None = None) -> None:
        self.config = config = config.validate()
        self.out_dir = Path(config.out_dir)
        env_local_rank = int(os.environ.get("LOCAL_RANK", "0"))
        self.device = resolve_device(config.device, env_local_rank)
        autocast_context(config.dtype, self.device)  # refuses fp16 without CUDA before any work
        self.info = setup_distributed(self.device)
        if config.deterministic:
            make_deterministic()
        seed_everything(config.seed)
        self.train_set, self.val_set = build_datasets(config)
        self.network = network.to(self.device) if network is not None else build_network(config, self.device)
        self.optimizer = torch.optim.Adam(self.network.parameters(), lr=config.lr, weight_decay=config.weight_decay)
        self.scaler = torch.amp.GradScaler("cuda", enabled=config.dtype == "fp16")
        self.schedule = LearningRateSchedule.from_config(config)
        self.epoch, self.step_in_epoch, self.global_step = 0, 0, 0
        self.best: dict[str, Any] = {"mae": math.inf, "epoch": None}
        self.history: list[dict[str, float]] = []
        self.train_log: list[dict[str, float]] = []
        self.last_checkpoint: Path | None = None
        self._interrupt_requested = False
        self._in_step = False
        if config.resume:
            self._resume(resolve_checkpoint(config.resume, self.out_dir))
        forward = TrainingForward(self.network, config.checkpoint_chunk)
        if self.info.distributed:
            ids = [self.device.index] if self.device.type == "cuda" else None
            forward = nn.parallel.DistributedDataParallel(forward, device_ids=ids)
        self.forward = forward
        self.steps_per_epoch = dist_utils.steps_in_epoch(len(self.train_set), config.batch_size, self.info,
                                                         config.steps_per_epoch)
        if self.steps_per_epoch < 1:
            raise AarmvsError(f"train: {len(self.train_set)} samples give no full step of batch "
                              f"{config.batch_size} x {self.info.world_size} processes; lower batch_size")
        self.writer = None

    # Set-up helpers ----------------------------------------------------------------------------
    def _tensorboard(self):
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # tensorboard is an optional extra ([train])
            return None
        return SummaryWriter(str(self.out_dir / "tensorboard"))

    def _resume(self, folder: Path) -> None:
        state = load_checkpoint_state(folder, self.network)
        try:
            self.optimizer.load_state_dict(state["optimizer"])
            self.scaler.load_state_dict(state["scaler"])
        except (ValueError, KeyError, TypeError) as error:
            raise file_error(folder / STATE_JSON, f"optimiser state does not fit this network ({error})") from None
        self.epoch, self.step_in_epoch = state["epoch"], state["step_in_epoch"]
        self.global_step = state["global_step"]
        self.best, self.history, self.train_log = state["best"], state["history"], state["train_log"]
        try:
            set_rng_state(state["rng"])
        except (ValueError, KeyError, TypeError, IndexError, RuntimeError) as error:
            raise file_error(folder / STATE_JSON, f"random-number state is malformed ({error})") from None
        self.last_checkpoint = folder
        self._say(f"resumed from {folder} at epoch {self.epoch}, step {self.step_in_epoch} "
                  f"(global step {self.global_step})")

    def _say(self, message: str) -> None:
        if self.info.is_main:
            print(f"aarmvs train: {message}", file=sys.stderr, flush=True)

    # The loop ----------------------------------------------------------------------------------
    def run(self) -> TrainResult:
        """Trains until ``epochs`` (or ``max_steps``); a checkpoint is written on Ctrl-C. The output
        folder is locked for the run (:func:`aarmvs.io.lock.output_lock`)."""
        with main_rank_output_lock(self.out_dir, "train", self.info):
            self._refuse_to_replace_an_earlier_run()
            return self._run_locked()

    def _refuse_to_replace_an_earlier_run(self) -> None:
        """A fresh run (no ``resume``) never writes over the checkpoints of an earlier one in ``out_dir``."""
        problem = None
        pointer = self.out_dir / "checkpoints" / "latest"
        if self.info.is_main:
            try:
                check_output_folder(self.out_dir, "training")
            except AarmvsError as error:
                problem = error
        if problem is None and self.info.is_main and not self.config.resume and pointer.is_file():
            problem = file_error(self.out_dir, f"already holds a training run (checkpoints/latest: "
                                 f"{pointer.read_text().strip()}); continue it with --resume latest, or choose "
                                 "another --out-dir")
        if not self.info.agree(problem is None):
            raise problem or AarmvsError(f"{self.out_dir}: rank 0 found an earlier run there (see its message)")

    def _run_locked(self) -> TrainResult:
        self.writer = self._tensorboard() if self.info.is_main else None
        if self.info.is_main:
            write_manifest(self.out_dir, "training")
            save_config(self.config, self.out_dir / "config.json")
        try:
            with self._stop_after_step_on_ctrl_c():
                self._loop()
        except KeyboardInterrupt:
            if self._in_step:  # a second Ctrl-C mid-step: the weights may be half-updated, keep the last one
                self._say(f"interrupted inside a step; the last checkpoint is {self.last_checkpoint}")
            else:
                self._say(f"interrupted at global step {self.global_step}; writing a checkpoint")
                self._checkpoint(f"step_{self.global_step:06d}")
            raise
        finally:
            if self.writer is not None:
                self.writer.close()
        best = self.out_dir / "checkpoints" / "best"
        return TrainResult(self.global_step, self.epoch, self.step_in_epoch, self.last_checkpoint,
                           best if best.is_dir() else None, self.history, self.train_log)

    @contextlib.contextmanager
    def _stop_after_step_on_ctrl_c(self):
        """The first Ctrl-C lets the running step finish (so the checkpoint is a clean step boundary and
        all ranks stop at the same one); a second one interrupts at once."""
        import signal
        import threading

        if threading.current_thread() is not threading.main_thread():
            yield
            return

        def request_stop(signum, frame):
            if self._interrupt_requested:
                raise KeyboardInterrupt
            self._interrupt_requested = True
            self._say("Ctrl-C: stopping after this step (press again to stop at once)")

        previous = signal.signal(signal.SIGINT, request_stop)
        try:
            yield
        finally:
            signal.signal(signal.SIGINT, previous)

    def _loop(self) -> None:
        """Epochs until done or ``max_steps``."""
        if self.config.validate_first and self.val_set is not None and self.global_step == 0 and not self.history:
            self._record_validation({"epoch": 0, "global_step": 0, "lr": self.schedule.at(0),
                                     "train_loss": float("nan")})
        while self.epoch < self.config.epochs and not self._reached_max_steps():
            if not self._train_epoch():
                break
            self._end_epoch()
        if self.step_in_epoch > 0:  # stopped mid-epoch by max_steps
            self._checkpoint(f"step_{self.global_step:06d}")

    def _reached_max_steps(self) -> bool:
        return self.config.max_steps is not None and self.global_step >= self.config.max_steps

    def _loader(self, indices: list[int], batch_size: int) -> DataLoader:
        return DataLoader(self.train_set, batch_size=batch_size, sampler=indices,
                          num_workers=self.config.num_workers, pin_memory=self.device.type == "cuda",
                          persistent_workers=False)

    def _train_epoch(self) -> bool:
        """Trains the rest of the current epoch; False when it stopped early (max_steps)."""
        config = self.config
        lr = self.schedule.apply(self.optimizer, self.epoch)
        indices = dist_utils.rank_indices(len(self.train_set), config.batch_size, config.seed, self.epoch,
                                          self.info, self.step_in_epoch, self.steps_per_epoch)
        loader = self._loader(indices, config.batch_size)
        self.forward.train()
        from tqdm import tqdm

        bar = tqdm(loader, total=self.steps_per_epoch - self.step_in_epoch, desc=f"epoch {self.epoch + 1}/{config.epochs}",
                   unit="step", disable=not (config.progress and self.info.is_main), file=sys.stderr,
                   dynamic_ncols=True)
        started = time.perf_counter()
        for batch in bar:
            self._in_step = True
            loss, train_mae, stop = self._step(batch)
            self.step_in_epoch += 1
            self.global_step += 1
            self._in_step = False
            bar.set_postfix(loss=f"{loss:.3f}", mae=f"{train_mae:.2f}", lr=f"{lr:.2e}")
            if self.global_step % config.log_every == 0 or self.step_in_epoch == self.steps_per_epoch:
                self._log_train(loss, train_mae, lr, time.perf_counter() - started)
            if stop:
                bar.close()
                raise KeyboardInterrupt
            if self._reached_max_steps() and self.step_in_epoch < self.steps_per_epoch:
                bar.close()
                return False
        bar.close()
        return True

    def _step(self, batch: dict[str, torch.Tensor]) -> tuple[float, float, bool]:
        """One optimiser step; returns the loss and train depth error averaged over ranks, and whether
        any rank was asked to stop (Ctrl-C)."""
        config = self.config
        moved = {k: v.to(self.device, non_blocking=True) for k, v in batch.items()}
        with autocast_context(config.dtype, self.device):
            loss, depth = self.forward(moved["images"], moved["projections"], moved["depth_values"],
                                       moved["depth"], moved["mask"])
        self.optimizer.zero_grad(set_to_none=True)
        self.scaler.scale(loss).backward()
        if config.grad_clip > 0:
            self.scaler.unscale_(self.optimizer)
            nn.utils.clip_grad_norm_(self.network.parameters(), config.grad_clip)
        self.scaler.step(self.optimizer)
        self.scaler.update()
        errors = DepthErrorSums(tuple(config.val_thresholds))
        errors.add(depth, moved["depth"], moved["mask"])
        # One collective per step carries the logged values and the Ctrl-C flag: every rank stops together.
        summary = torch.tensor([float(loss.detach()), errors.absolute_error, errors.pixels,
                                float(self._interrupt_requested), float(self._diverged(loss))], dtype=torch.float64,
                               device=self.device if self.device.type == "cuda" else "cpu")
        summary = self.info.all_reduce_sum(summary).cpu().tolist()
        if summary[4] > 0:  # every rank stops at the same step; no checkpoint of this state is written
            last = f"the last good checkpoint is {self.last_checkpoint}" if self.last_checkpoint else \
                "no checkpoint was written"
            raise AarmvsError(f"{self.out_dir}: training diverged at global step {self.global_step + 1} (loss "
                              f"{summary[0] / self.info.world_size:g}, or weights no longer finite) and stopped; "
                              f"{last}; lower --lr (now {self.optimizer.param_groups[0]['lr']:g})")
        pixels = summary[2] if summary[2] > 0 else float("nan")
        return summary[0] / self.info.world_size, summary[1] / pixels, summary[3] > 0

    def _diverged(self, loss: torch.Tensor) -> bool:
        """The loss is not finite (without a loss scaler, which skips such steps itself) or a weight is not."""
        if not bool(torch.isfinite(loss.detach())) and not self.scaler.is_enabled():
            return True
        return not all(bool(torch.isfinite(p).all()) for p in self.network.parameters())

    def _log_train(self, loss: float, train_mae: float, lr: float, seconds: float) -> None:
        row = {"global_step": self.global_step, "epoch": self.epoch, "lr": lr, "loss": loss,
               "train_mae": train_mae, "seconds": round(seconds, 3)}
        self.train_log.append(row)
        if self.info.is_main:
            write_csv(self.out_dir / "train.csv", self.train_log)
            if self.writer is not None:
                self.writer.add_scalar("train/loss", loss, self.global_step)
                self.writer.add_scalar("train/mae", train_mae, self.global_step)
                self.writer.add_scalar("train/lr", lr, self.global_step)

    def _end_epoch(self) -> None:
        """Validation, logs, plot, the epoch checkpoint and the best copy."""
        completed = self.epoch + 1
        self.epoch, self.step_in_epoch = completed, 0
        row: dict[str, float] = {"epoch": completed, "global_step": self.global_step,
                                 "lr": self.schedule.at(completed - 1)}
        epoch_losses = [r["loss"] for r in self.train_log if r["epoch"] == completed - 1]
        row["train_loss"] = float(np.mean(epoch_losses)) if epoch_losses else float("nan")
        is_best = self._record_validation(row)
        name = f"epoch_{completed:03d}"
        self._checkpoint(name)
        if self.info.is_main and is_best:
            copy_checkpoint(self.out_dir / "checkpoints" / name, self.out_dir / "checkpoints" / "best")

    def _record_validation(self, row: dict[str, float]) -> bool:
        """Validates (when there is a validation set), appends ``row`` to the history, writes the CSV,
        the plot and TensorBoard; True when this is the best validation so far."""
        if self.val_set is not None:
            row.update({f"val_{k}": v for k, v in self.run_validation().items()})
            self._say("epoch {}: validation mean abs error {:.3f}, ".format(row["epoch"], row["val_mae"]) + ", ".join(
                f"within {t:g}: {100 * row[f'val_within_{t:g}']:.1f}%" for t in self.config.val_thresholds))
        self.history.append(row)
        is_best = self.val_set is not None and row["epoch"] > 0 and row["val_mae"] < self.best["mae"]
        if is_best:
            self.best = {"mae": row["val_mae"], "epoch": row["epoch"]}
        if self.info.is_main:
            write_csv(self.out_dir / "validation.csv", self.history)
            if self.val_set is not None:
                plot_validation(self.history, self.out_dir / "validation.png")
            if self.writer is not None:
                for key, value in row.items():
                    if key.startswith("val_"):
                        self.writer.add_scalar(f"val/{key[4:]}", value, self.global_step)
        return is_best

    @torch.no_grad()
    def run_validation(self) -> dict[str, float]:
        """Mean absolute depth error and the shares within the thresholds over the validation set
        (this rank's shard, summed over ranks), with the inference forward."""
        self.network.eval()
        sums = DepthErrorSums(tuple(self.config.val_thresholds))
        loader = DataLoader(self.val_set, batch_size=self.config.batch_size,
                            sampler=dist_utils.shard(len(self.val_set), self.info),
                            num_workers=self.config.num_workers)
        from tqdm import tqdm

        # Inference in the training precision: bf16 runs the bf16 sweep, fp32 and fp16 the fp32 one.
        settings = InferenceSettings(dtype=torch.bfloat16 if self.config.dtype == "bf16" else None)
        for batch in tqdm(loader, desc="validation", unit="batch", leave=False, file=sys.stderr,
                          disable=not (self.config.progress and self.info.is_main)):
            moved = {k: v.to(self.device) for k, v in batch.items()}
            output = self.network(moved["images"], moved["projections"], moved["depth_values"], settings)
            sums.add(output["depth"], moved["depth"], moved["mask"])
        self.network.train()
        return sums.reduced(self.info).metrics()

    def _checkpoint(self, name: str) -> None:
        """Writes ``checkpoints/<name>`` and the ``latest`` pointer (rank 0 only), then syncs ranks."""
        folder = self.out_dir / "checkpoints" / name
        if self.info.is_main:
            state = {
                "format": STATE_FORMAT, "config": self.config.to_dict(), "epoch": self.epoch,
                "step_in_epoch": self.step_in_epoch, "global_step": self.global_step,
                "optimizer": self.optimizer.state_dict(),
                "scaler": self.scaler.state_dict(), "rng": rng_state(), "best": self.best,
                "history": self.history, "train_log": self.train_log,
            }
            write_checkpoint(folder, self.network, state)
            atomic_write_text(folder.parent / "latest", name + "\n")
        self.last_checkpoint = folder
        self.info.barrier()


# Outputs ---------------------------------------------------------------------------------------------
def copy_checkpoint(source: Path, target: Path) -> None:
    """Replaces ``target`` with a copy of ``source`` (the old copy goes only once the new one is complete)."""
    with atomic_folder(target) as staging:
        shutil.copytree(source, staging, dirs_exist_ok=True)


def plot_validation(history: list[dict[str, float]], path: Path) -> None:
    """The validation curve (mean absolute depth error per epoch, and the threshold shares), as the
    paper's Figure 7."""
    plt = plots.pyplot()
    epochs = [row["epoch"] for row in history]
    figure, error_axis = plt.subplots(figsize=(6, 4), dpi=120)
    error_axis.plot(epochs, [row["val_mae"] for row in history], "o-", color="tab:red", label="mean abs error")
    error_axis.set_xlabel("epoch")
    error_axis.xaxis.set_major_locator(plt.MaxNLocator(integer=True))
    error_axis.set_ylabel("mean absolute depth error")
    share_axis = error_axis.twinx()
    for key in (k for k in history[0] if k.startswith("val_within_")):
        share_axis.plot(epochs, [100 * row[key] for row in history], "s--", label=f"within {key[11:]}")
    share_axis.set_ylabel("pixels within threshold (%)")
    lines = error_axis.get_legend_handles_labels()
    shares = share_axis.get_legend_handles_labels()
    error_axis.legend(lines[0] + shares[0], lines[1] + shares[1], loc="center right", fontsize=8)
    error_axis.set_title("validation during training")
    figure.tight_layout()
    plots.save_figure(figure, path)


def train(config: TrainConfig) -> TrainResult:
    """Runs one training (joins the process group under torchrun and leaves it at the end)."""
    try:
        return Trainer(config).run()
    finally:
        close_distributed()
