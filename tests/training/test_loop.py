"""The training loop end to end: it learns (synthetic scenes with exact ground truth), resumes exactly,
writes checkpoints that load for inference, validates and plots; and fine-tuning the released DTU
weights on the real 2-view DTU sample reports its validation error."""

from __future__ import annotations

import csv
import json
import subprocess
from pathlib import Path

import pytest
import torch

from aarmvs.training.options import TrainConfig
from aarmvs.model.streaming import depth_at_index
from aarmvs.training.state import read_state
from aarmvs.training.trainer import Trainer
from tests.support import SHARED, run_aarmvs_here

DTU_2VIEW = SHARED / "data" / "dtu_train_2view"


pytestmark = pytest.mark.usefixtures("single_thread")


def _loss_and_error(trainer: Trainer) -> tuple[float, float]:
    """Mean loss and mean absolute depth error of the network on every training sample."""
    from aarmvs.model.loss import masked_cross_entropy

    losses, errors = [], []
    with torch.no_grad():
        for index in range(len(trainer.train_set)):
            item = {k: v[None] for k, v in trainer.train_set[index].items()}
            log_probs = trainer.network.log_probabilities(item["images"], item["projections"], item["depth_values"])
            losses.append(float(masked_cross_entropy(log_probs, item["depth"], item["mask"], item["depth_values"])))
            depth = depth_at_index(item["depth_values"], log_probs.argmax(dim=1))
            errors.append(float((depth - item["depth"]).abs()[item["mask"]].mean()))
    return sum(losses) / len(losses), sum(errors) / len(errors)


@pytest.mark.slow
def test_training_on_synthetic_samples_lowers_loss_and_depth_error(tmp_path: Path) -> None:
    # 40x32 pixels and 8 hypotheses: cheap, and still only learning passes (the untrained network's loss
    # is about log 8 and its depth error near chance; after 30 steps about 0.38 and 0.13 of those).
    config = TrainConfig(layout="synthetic", root=str(tmp_path / "scenes"), synthetic_scenes=1, synthetic_views=3,
                         synthetic_size=[40, 32], num_views=3, max_size=(40, 32), num_depths=8, batch_size=1,
                         epochs=10, lr=1e-3, lr_gamma=1.0, num_workers=0, validation=False, progress=False,
                         out_dir=str(tmp_path / "run"), log_every=3, seed=3)
    trainer = Trainer(config)
    assert len(trainer.train_set) == 3
    loss_before, error_before = _loss_and_error(trainer)
    result = trainer.run()
    loss_after, error_after = _loss_and_error(trainer)
    assert result.global_step == 30
    assert loss_after <= 0.5 * loss_before, (loss_before, loss_after)
    assert error_after < 0.7 * error_before, (error_before, error_after)
    rows = list(csv.DictReader((tmp_path / "run" / "train.csv").open()))
    assert len(rows) == 10 and float(rows[-1]["loss"]) < float(rows[0]["loss"])


def _tiny_synthetic(tmp_path: Path, run: str, **changes) -> TrainConfig:
    values = dict(layout="synthetic", root=str(tmp_path / "scenes"), synthetic_scenes=1, synthetic_views=3,
                  synthetic_size=[32, 24], num_views=3, max_size=(32, 24), num_depths=8, batch_size=1, epochs=2,
                  lr=1e-3, num_workers=0, validation=False, progress=False, out_dir=str(tmp_path / run),
                  log_every=1, seed=7)
    values.update(changes)
    return TrainConfig(**values)


@pytest.mark.slow
def test_stop_and_resume_gives_the_weights_of_an_uninterrupted_run(tmp_path: Path) -> None:
    from aarmvs.model.weights import load_network

    whole = Trainer(_tiny_synthetic(tmp_path, "whole"))
    whole_result = whole.run()
    assert whole_result.global_step == 6 and whole_result.epoch == 2

    first = Trainer(_tiny_synthetic(tmp_path, "split", max_steps=2)).run()
    assert (first.global_step, first.epoch, first.step_in_epoch) == (2, 0, 2)
    assert first.last_checkpoint.name == "step_000002"
    resumed_trainer = Trainer(_tiny_synthetic(tmp_path, "split", resume="latest"))
    resumed = resumed_trainer.run()
    assert resumed.global_step == 6

    expected, actual = whole.network.state_dict(), resumed_trainer.network.state_dict()
    assert expected.keys() == actual.keys()
    for name in expected:
        assert torch.equal(expected[name], actual[name]), name
    assert [r["loss"] for r in resumed.train_log] == [r["loss"] for r in whole_result.train_log]
    # The epoch checkpoint's network part loads straight into inference.
    loaded = load_network(tmp_path / "split" / "checkpoints" / "epoch_002" / "model.safetensors")
    for name, value in loaded.state_dict().items():
        assert torch.equal(value, actual[name]), name
    assert (tmp_path / "split" / "checkpoints" / "latest").read_text().strip() == "epoch_002"


@pytest.mark.slow
@pytest.mark.weights
def test_fine_tuning_the_dtu_weights_on_the_real_2view_sample_reports_validation(tmp_path: Path) -> None:
    if not (DTU_2VIEW / "depth_map_0000.pfm").is_file():
        pytest.skip("shared/data/dtu_train_2view is not available")
    from aarmvs.model.weights import find_released

    try:
        find_released("dtu")
    except Exception as error:  # noqa: BLE001 - any lookup failure means the weights are absent here
        pytest.skip(f"released DTU weights not available: {error}")
    config = TrainConfig(root=str(DTU_2VIEW), num_views=2, val_lightings=[0], init="dtu", max_size=(80, 64),
                         num_depths=32, batch_size=1, epochs=1, steps_per_epoch=1, lr=1e-4, num_workers=0,
                         progress=False, out_dir=str(tmp_path / "ft"), validate_first=True)
    result = Trainer(config).run()
    start, row = result.history
    # 32 hypotheses over 425-935 mm are 16.5 mm apart; the released weights are far better than chance
    # (uniform guessing over the range would be off by ~150 mm), and one small step keeps them so.
    assert 0 < start["val_mae"] < 60 and start["val_within_8"] > 0.3
    assert 0 < row["val_mae"] < 1.5 * start["val_mae"]
    rows = list(csv.DictReader((tmp_path / "ft" / "validation.csv").open()))
    assert [int(r["epoch"]) for r in rows] == [0, 1]
    assert float(rows[1]["val_mae"]) == pytest.approx(row["val_mae"])
    assert (tmp_path / "ft" / "validation.png").stat().st_size > 1000
    assert (result.best_checkpoint / "model.safetensors").is_file()


@pytest.mark.slow
def test_ctrl_c_writes_a_checkpoint_that_resumes(tmp_path: Path) -> None:
    import os
    import signal
    import sys
    import time

    aarmvs = Path(sys.executable).with_name("aarmvs")
    run = tmp_path / "run"
    flags = ["--layout", "synthetic", "--root", str(tmp_path / "scenes"), "--synthetic-scenes", "1",
             "--synthetic-views", "3", "--synthetic-size", "32", "24", "--num-views", "3", "--max-size", "32x24",
             "--num-depths", "8", "--batch-size", "1", "--epochs", "50", "--num-workers", "0",
             "--no-validation", "--no-progress", "--log-every", "1", "--out-dir", str(run)]
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    process = subprocess.Popen([str(aarmvs), "train", *flags], env=env, stderr=subprocess.PIPE, text=True)
    try:
        deadline = time.monotonic() + 240
        while not (run / "train.csv").is_file() and time.monotonic() < deadline and process.poll() is None:
            time.sleep(0.2)
        assert (run / "train.csv").is_file(), "training did not start"
        process.send_signal(signal.SIGINT)
        _, stderr = process.communicate(timeout=120)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 130, stderr[-2000:]
    name = (run / "checkpoints" / "latest").read_text().strip()
    assert name.startswith("step_") and (run / "checkpoints" / name / "state.json").is_file()
    stopped_at = int(name[5:])
    assert stopped_at >= 1
    state = read_state(run / "checkpoints" / name)
    assert state["global_step"] == stopped_at
    # The checkpoint resumes (in this process: the signal above is what needs a process of its own).
    resumed = run_aarmvs_here("train", "--resume", "latest", "--out-dir", str(run), "--max-steps", str(stopped_at + 1))
    assert resumed.returncode == 0, resumed.stderr[-2000:]
    assert f"trained {stopped_at + 1} steps" in resumed.stdout


@pytest.mark.slow
def test_deterministic_runs_repeat_bit_for_bit(tmp_path: Path) -> None:
    from tests.support import run_aarmvs

    flags = ["--layout", "synthetic", "--root", str(tmp_path / "scenes"), "--synthetic-scenes", "1",
             "--synthetic-views", "3", "--synthetic-size", "32", "24", "--num-views", "3", "--max-size", "32x24",
             "--num-depths", "8", "--batch-size", "1", "--epochs", "1", "--num-workers", "0", "--no-validation",
             "--no-progress", "--log-every", "1", "--deterministic"]
    runs = []
    # The first run in this process (with whatever state its earlier tests left), the second in a fresh
    # interpreter (other addresses, hash seed, start-up): the same bits from both.
    for name, run in (("first", _train_deterministic_here), ("second", run_aarmvs)):
        result = run("train", *flags, "--out-dir", str(tmp_path / name), env_extra={"OMP_NUM_THREADS": "2"})
        assert result.returncode == 0, result.stderr[-2000:]
        config = json.loads((tmp_path / name / "config.json").read_text())
        assert config["deterministic"] is True
        runs.append(((tmp_path / name / "checkpoints" / "epoch_001" / "model.safetensors").read_bytes(),
                     [row["loss"] for row in csv.DictReader((tmp_path / name / "train.csv").open())]))
    assert runs[0] == runs[1]


def _train_deterministic_here(*args: str, env_extra: dict[str, str]) -> subprocess.CompletedProcess[str]:
    """``aarmvs ARGS`` in this process with ``env_extra``'s torch threads; the global switches that
    ``--deterministic`` turns (deterministic kernels, one thread, cuDNN's and cuBLAS's settings) are put back."""
    import os

    threads, deterministic = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    workspace = os.environ.get("CUBLAS_WORKSPACE_CONFIG")
    cudnn = torch.backends.cudnn.benchmark, torch.backends.cudnn.deterministic
    torch.set_num_threads(int(env_extra["OMP_NUM_THREADS"]))
    try:
        return run_aarmvs_here(*args)
    finally:
        torch.use_deterministic_algorithms(deterministic)
        torch.set_num_threads(threads)
        torch.backends.cudnn.benchmark, torch.backends.cudnn.deterministic = cudnn
        if workspace is None:
            os.environ.pop("CUBLAS_WORKSPACE_CONFIG", None)
        else:
            os.environ["CUBLAS_WORKSPACE_CONFIG"] = workspace


def _train_here(*flags: str) -> int:
    """``aarmvs train FLAGS`` in this process, quietly: the exit code."""
    import io
    from contextlib import redirect_stdout

    from aarmvs.cli import main

    with redirect_stdout(io.StringIO()):
        return main(["train", *flags])


@pytest.mark.slow
def test_a_fresh_run_never_replaces_an_earlier_one_and_a_diverging_one_keeps_the_last_good_checkpoint(
        tmp_path: Path) -> None:
    """Two refusals over one earlier run (it is trained once for both): a fresh run into its folder stops
    with one line and changes nothing; a resumed run that diverges stops with one line and keeps the last
    good checkpoint."""
    from tests.support import one_error_line

    flags = ["--layout", "synthetic", "--root", str(tmp_path / "scenes"), "--synthetic-scenes", "1",
             "--synthetic-views", "3", "--synthetic-size", "32", "24", "--num-views", "3", "--max-size", "32x24",
             "--num-depths", "8", "--batch-size", "1", "--num-workers", "0", "--no-validation", "--no-progress",
             "--out-dir", str(tmp_path / "run")]
    assert _train_here(*flags, "--epochs", "1") == 0  # the earlier (good) run
    files = sorted(p for p in (tmp_path / "run").rglob("*") if p.is_file())
    before = {p: p.read_bytes() for p in files}
    line = one_error_line(run_aarmvs_here("train", *flags, "--epochs", "1", "--lr", "0.01"))
    assert f"{tmp_path / 'run'}: already holds a training run (checkpoints/latest: epoch_001)" in line
    assert {p: p.read_bytes() for p in files} == before
    assert sorted(p for p in (tmp_path / "run").rglob("*") if p.is_file()) == files

    checkpoints = tmp_path / "run" / "checkpoints"
    before = {p: p.read_bytes() for p in checkpoints.rglob("*") if p.is_file()}
    result = run_aarmvs_here("train", *flags, "--epochs", "2", "--resume", "latest", "--lr", "1e30")
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr[-3000:]
    line = result.stderr.strip().splitlines()[-1]
    assert "training diverged at global step" in line and f"the last good checkpoint is {checkpoints / 'epoch_001'}" \
        in line
    assert {p: p.read_bytes() for p in checkpoints.rglob("*") if p.is_file()} == before  # no NaN checkpoint
