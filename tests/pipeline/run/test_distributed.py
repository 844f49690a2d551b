"""Sharding over ranks: two CPU processes under torchrun give the same outputs as one process."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from aarmvs.device import resolve_device
from aarmvs.distributed import DistributedContext, setup_distributed
from tests.support import SHARED

WEIGHTS = SHARED / "weights" / "model_dtu_v2.ckpt"
BIN = Path(sys.executable).parent
# The evaluation's numbers are kept (summary.json), its plots left out: they are rank 0's alone and
# cost more than the depth maps here.
TINY_FLAGS = ["--preset", "fast", "--max-size", "64x48", "--num-views", "3", "--num-depths", "16",
              "--interval-scale", "12", "--device", "cpu", "--quiet", "--confidence", "0.05", "--no-eval-plots"]


def test_shards_cover_every_view_once() -> None:
    views = list(range(11))
    shards = [DistributedContext(rank, 3, rank).shard(views) for rank in range(3)]
    assert sorted(sum(shards, [])) == views
    assert shards[0] == [0, 3, 6, 9]


def test_single_process_context_without_torchrun(monkeypatch) -> None:
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    context = setup_distributed("cpu")
    assert context.is_main and not context.initialized and context.agree(False) is False
    assert resolve_device("cpu").type == "cpu"
    values = torch.ones(3)
    context.barrier()
    assert not context.distributed and context.all_reduce_sum(values) is values


@pytest.fixture(scope="module")
def tiny_scene(tmp_path_factory) -> Path:
    from aarmvs.synthetic.scene import generate_scene

    return generate_scene(tmp_path_factory.mktemp("scene") / "synthetic", views=4, size=(128, 96), seed=3)


def _run(command: list[str], env_extra: dict | None = None) -> subprocess.CompletedProcess:
    env = {**os.environ, "OMP_NUM_THREADS": "1", **(env_extra or {})}
    env.pop("WORLD_SIZE", None)
    return subprocess.run(command, capture_output=True, text=True, timeout=600, env=env)


@pytest.mark.slow
@pytest.mark.weights
def test_two_ranks_match_one(tiny_scene: Path, tmp_path: Path) -> None:
    if not WEIGHTS.exists():
        pytest.skip("needs ../shared/weights/model_dtu_v2.ckpt")
    from aarmvs.io.pfm import read_pfm
    from aarmvs.io.ply import read_ply

    flags = [str(tiny_scene), "--weights", str(WEIGHTS), *TINY_FLAGS]
    # The one process is a fresh one too: bit-for-bit equality holds between fresh processes, not with
    # a test process whose earlier tests changed torch's global state.
    single = _run([str(BIN / "aarmvs"), "reconstruct", *flags, "-o", str(tmp_path / "one")])
    assert single.returncode == 0, single.stderr
    # One launch of two ranks, each running its own worker processes on its shard (2 views each, one
    # per worker): the sharding over ranks, rank 0's fusion of every rank's views and the workers under
    # a rank all show in its outputs; a rank's views computed in its own process are the single run's code.
    torchrun = [str(BIN / "torchrun"), "--standalone", "--nproc-per-node", "2", str(BIN / "aarmvs"), "reconstruct", *flags]
    double = _run([*torchrun, "--workers", "2", "-o", str(tmp_path / "two")])
    assert double.returncode == 0, double.stderr
    assert double.stdout.count("points:") == 1  # only rank 0 fuses and reports
    for view_id in range(4):
        name = f"{view_id:08d}.pfm"
        np.testing.assert_array_equal(read_pfm(tmp_path / "one" / "depth" / name),
                                      read_pfm(tmp_path / "two" / "depth" / name))
    one, two = read_ply(tmp_path / "one" / "fused.ply"), read_ply(tmp_path / "two" / "fused.ply")
    assert len(one.points) == len(two.points) > 0
    summary = json.loads((tmp_path / "two" / "summary.json").read_text())
    assert summary["views"] == 4 and summary["computed"] == 4
