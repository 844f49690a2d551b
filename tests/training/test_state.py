"""The training state runs no code when loaded: JSON + safetensors, exact round trips, crafted files refused
with one line (through the real ``aarmvs train --resume``)."""

from __future__ import annotations

import json
import pickle
import random
from pathlib import Path

import numpy as np
import pytest
import torch

from aarmvs.errors import AarmvsError
from aarmvs.training.state import read_state, write_state
from aarmvs.training.trainer import rng_state, set_rng_state
from tests.support import one_error_line, run_aarmvs_here

TINY_TRAIN = ["--layout", "synthetic", "--synthetic-scenes", "1", "--synthetic-views", "3", "--synthetic-size", "32",
              "24", "--num-views", "3", "--max-size", "32x24", "--num-depths", "8", "--batch-size", "1",
              "--epochs", "1", "--num-workers", "0", "--no-validation", "--no-progress"]


class RunsACommand:
    """A pickle whose loading runs ``touch MARKER`` (what a crafted ``state.pt`` does)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        import os

        return os.system, (f"touch {self.marker}",)


def test_optimiser_and_rng_states_round_trip_exactly(tmp_path: Path) -> None:
    model = torch.nn.Linear(3, 2)
    optimizer = torch.optim.Adam(model.parameters(), lr=1e-3)
    model(torch.randn(4, 3)).sum().backward()
    optimizer.step()
    random.random(), np.random.rand(), torch.rand(1)
    state = {"optimizer": optimizer.state_dict(), "rng": rng_state(), "best": {"mae": float("inf"), "epoch": None},
             "history": [{"epoch": 1, "val_mae": 2.5}], "format": 2}
    write_state(tmp_path, state)
    assert not list(tmp_path.glob("*.pt")) and json.loads((tmp_path / "state.json").read_text())
    loaded = read_state(tmp_path)
    assert loaded["best"] == {"mae": float("inf"), "epoch": None} and loaded["history"] == state["history"]
    assert loaded["optimizer"]["param_groups"] == state["optimizer"]["param_groups"]
    for key, moments in state["optimizer"]["state"].items():  # integer keys survive JSON
        for name, value in moments.items():
            assert torch.equal(loaded["optimizer"]["state"][key][name], value), (key, name)
    expected = (random.random(), float(np.random.rand()), float(torch.rand(1)))
    set_rng_state(loaded["rng"])
    assert (random.random(), float(np.random.rand()), float(torch.rand(1))) == expected
    restored = torch.optim.Adam(model.parameters(), lr=1e-3)
    restored.load_state_dict(loaded["optimizer"])


def test_crafted_pickle_state_is_refused_and_runs_nothing(tmp_path: Path) -> None:
    checkpoint = tmp_path / "crafted"
    checkpoint.mkdir()
    marker = tmp_path / "code-ran"
    (checkpoint / "state.pt").write_bytes(pickle.dumps({"format": 1, "payload": RunsACommand(marker)}))
    # The file really is hostile: unpickling it runs the command.
    pickle.loads((checkpoint / "state.pt").read_bytes())
    assert marker.exists()
    marker.unlink()

    result = run_aarmvs_here("train", *TINY_TRAIN, "--root", str(tmp_path / "scenes"),
                             "--out-dir", str(tmp_path / "run"), "--resume", str(checkpoint))
    line = one_error_line(result)
    assert "state.pt" in line and "never loaded" in line and not marker.exists()


def test_a_state_json_with_an_unknown_marker_is_refused(tmp_path: Path) -> None:
    write_state(tmp_path, {"format": 2, "rng": (1, 2)})
    (tmp_path / "state.json").write_text(json.dumps({"format": 2, "rng": {"$pickle": "gASV..."}}))
    with pytest.raises(AarmvsError, match=r"state\.json: unknown entry"):
        read_state(tmp_path)
    (tmp_path / "state.json").write_text(json.dumps({"format": 2, "rng": {"$tensor": "t99"}}))
    with pytest.raises(AarmvsError, match="does not hold"):
        read_state(tmp_path)


def test_nan_learning_rate_is_one_line(tmp_path: Path) -> None:
    result = run_aarmvs_here("train", *TINY_TRAIN, "--root", str(tmp_path / "scenes"),
                             "--out-dir", str(tmp_path / "run"), "--lr", "nan")
    assert one_error_line(result) == "aarmvs train: error: train: lr must be a finite number, got nan"
    assert not (tmp_path / "run").exists()
