"""Two gloo processes under torchrun take the same step: identical weights on both ranks, one
checkpoint (written by rank 0), and weights that differ from the starting ones."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

TORCHRUN = Path(sys.executable).with_name("torchrun")

WORKER = textwrap.dedent('''
    import sys
    from pathlib import Path
    import torch
    torch.set_num_threads(1)
    from aarmvs.training.options import TrainConfig
    from aarmvs.training.trainer import Trainer
    from aarmvs.distributed import close_distributed

    out = Path(sys.argv[1])
    config = TrainConfig(layout="synthetic", root=str(out / "scenes"), synthetic_scenes=1, synthetic_views=3,
                         synthetic_size=[32, 24], num_views=3, max_size=(32, 24), num_depths=8, batch_size=1,
                         epochs=1, num_workers=0, validation=False, progress=False, out_dir=str(out / "run"),
                         seed=11, max_steps=1)
    trainer = Trainer(config)
    rank = trainer.info.rank
    initial = {name: value.clone() for name, value in trainer.network.state_dict().items()}
    torch.save({"initial": initial, "world": trainer.info.world_size, "steps": trainer.steps_per_epoch},
               out / f"info{rank}.pt")
    trainer.run()
    torch.save(trainer.network.state_dict(), out / f"rank{rank}.pt")
    close_distributed()
''')


@pytest.mark.slow
def test_two_gloo_processes_finish_a_step_with_identical_weights(tmp_path: Path) -> None:
    if not TORCHRUN.is_file():
        pytest.skip("torchrun is not installed next to this python")
    from aarmvs.training.datasets import synthetic_scene_folders

    synthetic_scene_folders(tmp_path / "scenes", 1, 3, (32, 24), 11)  # generated once, before the ranks start
    script = tmp_path / "worker.py"
    script.write_text(WORKER)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    completed = subprocess.run(
        [str(TORCHRUN), "--standalone", "--nproc-per-node", "2", str(script), str(tmp_path)],
        capture_output=True, text=True, timeout=300, env=env,
    )
    assert completed.returncode == 0, completed.stderr[-3000:]
    info = [torch.load(tmp_path / f"info{r}.pt") for r in range(2)]
    assert all(i["world"] == 2 and i["steps"] == 1 for i in info)  # 3 samples, 2 ranks x batch 1: one step
    weights = [torch.load(tmp_path / f"rank{r}.pt") for r in range(2)]
    assert weights[0].keys() == weights[1].keys()
    for name in weights[0]:
        assert torch.equal(weights[0][name], weights[1][name]), name
    checkpoints = sorted(p.name for p in (tmp_path / "run" / "checkpoints").iterdir())
    assert checkpoints == ["epoch_001", "latest"]
    # The step changed the weights (so the equality above is not that of untouched copies).
    initial = info[0]["initial"]
    assert sum(not torch.equal(initial[name], weights[0][name]) for name in initial) > len(initial) // 2
