"""Training options: defaults, validation, config files (JSON/TOML) with flag overrides, the CLI,
the learning-rate schedules and the deterministic sharded data order."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from aarmvs.distributed import DistributedContext
from aarmvs.errors import AarmvsError
from aarmvs.training import sampler as dist_utils
from aarmvs.training.options import TrainConfig, load_config
from aarmvs.training.schedule import LearningRateSchedule


def test_defaults_are_the_papers_setting() -> None:
    config = TrainConfig(root="data")
    config.validate()
    assert (config.num_views, config.num_depths, config.max_size) == (7, 192, (160, 128))
    assert (config.lr, config.schedule, config.lr_gamma) == (1e-3, "exponential", 0.9)
    assert config.lightings is None and config.reversed_copies is False


@pytest.mark.parametrize("change, message", [
    ({"layout": "kitti"}, "layout"), ({"num_views": 1}, "num_views"), ({"dtype": "fp8"}, "dtype"),
    ({"max_size": (0, 64)}, "max_size"),
    ({"lightings": [7]}, "lightings"), ({"depth_min": 900.0, "depth_max": 400.0}, "depth_max"),
    ({"root": None}, "root"), ({"max_steps": 0}, "max_steps"), ({"lr": 0.0}, "lr"),
    ({"num_depths": 10**6}, "num_depths must be at most 4096"),
    ({"max_size": (20000, 128)}, "max_size sides must be at most 16384"), ({"num_views": 65}, "num_views must be at most 64"),
])
def test_validate_names_the_bad_option(change: dict, message: str) -> None:
    config = TrainConfig(root="data").updated(change)
    with pytest.raises(AarmvsError, match=message):
        config.validate()


def test_toml_sections_then_flags(tmp_path: Path) -> None:
    path = tmp_path / "run.toml"
    path.write_text('[data]\nroot = "dtu"\nnum_views = 5\nmax_size = [80, 64]\n[optim]\nlr = 5e-4\nschedule = "cosine"\n')
    config = load_config(path, {"num_views": 3})
    assert (config.root, config.num_views, config.max_size, config.lr, config.schedule) == (
        "dtu", 3, (80, 64), 5e-4, "cosine")
    json_path = tmp_path / "run.json"
    json_path.write_text(json.dumps({"root": "x", "bogus": 1}))
    with pytest.raises(AarmvsError, match=r"run\.json.*bogus"):
        load_config(json_path)
    (tmp_path / "bad.toml").write_text("root = ")
    with pytest.raises(AarmvsError, match="bad.toml"):
        load_config(tmp_path / "bad.toml")


@pytest.mark.parametrize(("text", "message"), [
    ('[data]\nnum_views = "seven"\n', 'field num_views: expected an integer, got "seven"'),
    ('[data]\nviews = "seven"\n', 'field num_views: expected an integer, got "seven"'),  # a deprecated name
    ("[optim]\nlr = [1]\n", "field lr: expected a number, got [1]"),
    ('[data]\nlightings = [1, "a"]\n', 'field lightings.1: expected an integer, got "a"'),
    ("[run]\nvalidation = 1\n", "field validation: expected true or false, got 1"),
])  # fmt: skip
def test_a_config_file_value_of_the_wrong_type_is_named(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "run.toml"
    path.write_text(text)
    with pytest.raises(AarmvsError) as caught:
        load_config(path)
    assert str(caught.value) == f"{path}: {message}"


def test_every_option_has_help() -> None:
    import dataclasses

    from aarmvs.cli._options import field_help

    helps = field_help(TrainConfig)
    assert {f.name for f in dataclasses.fields(TrainConfig)} == set(helps)


def test_cli_flags_map_onto_the_config() -> None:
    from aarmvs.cli import build_parser
    from aarmvs.cli.train import config_overrides

    args = build_parser().parse_args(["train", "--root", "d", "--lightings", "all", "--val-lightings", "0", "3",
                                      "--no-validation", "--init", "none", "--num-depths", "48",
                                      "--max-size", "80x64", "--dtype", "bf16", "--num-views", "3"])
    overrides = config_overrides(args)
    assert overrides == {"root": "d", "lightings": None, "val_lightings": [0, 3], "validation": False,
                         "init": None, "num_depths": 48, "max_size": (80, 64), "dtype": "bf16", "num_views": 3}
    config = load_config(None, overrides).validate()
    assert (config.num_depths, config.max_size, config.dtype, config.num_views) == (48, (80, 64), "bf16", 3)


def test_deprecated_names_still_work_with_one_note(tmp_path: Path, capsys) -> None:
    """The earlier releases' flags and config keys (--num-depth, --views, --precision, --width --height)."""
    from aarmvs.cli import build_parser
    from aarmvs.cli.train import config_overrides

    args = build_parser().parse_args(["train", "--root", "d", "--num-depth", "48", "--views", "3",
                                      "--precision", "bf16", "--width", "80", "--height", "64"])
    config = load_config(None, config_overrides(args)).validate()
    assert (config.num_depths, config.num_views, config.dtype, config.max_size) == (48, 3, "bf16", (80, 64))
    note = capsys.readouterr().err.strip().splitlines()
    assert len(note) == 1 and "deprecated" in note[0] and "--num-depth" in note[0] and "--num-depths" in note[0], note
    # An earlier run's config.json (as --resume reads it): its old keys, and a new name wins over an old one.
    stored = tmp_path / "config.json"
    stored.write_text(json.dumps({"root": "d", "views": 5, "num_depth": 96, "width": 96, "precision": "fp32"}))
    config = load_config(stored, {"num_views": 4})
    assert (config.num_views, config.num_depths, config.max_size, config.dtype) == (4, 96, (96, 128), "fp32")
    assert "deprecated" in capsys.readouterr().err


def test_schedules() -> None:
    paper = LearningRateSchedule("exponential", lr=1e-3, gamma=0.9)
    assert [round(paper.at(e), 12) for e in range(3)] == [1e-3, 9e-4, 8.1e-4]
    cosine = LearningRateSchedule("cosine", lr=1e-3, lr_min=2e-6, epochs=6)
    assert cosine.at(0) == pytest.approx(1e-3) and cosine.at(6) == pytest.approx(2e-6)
    assert cosine.at(3) == pytest.approx((1e-3 + 2e-6) / 2)
    assert all(cosine.at(e) > cosine.at(e + 1) for e in range(6))


def test_rank_indices_split_each_global_batch_and_resume_mid_epoch() -> None:
    ranks = [DistributedContext(r, 2) for r in range(2)]
    order = dist_utils.epoch_order(23, seed=5, epoch=1)
    assert sorted(order) == list(range(23))
    assert not np.array_equal(order, dist_utils.epoch_order(23, seed=5, epoch=2))
    per_rank = [dist_utils.rank_indices(23, 3, 5, 1, info) for info in ranks]
    assert dist_utils.steps_in_epoch(23, 3, ranks[0]) == 3 and all(len(p) == 9 for p in per_rank)
    for step in range(3):  # step s of the two ranks together is the global slice s
        together = per_rank[0][3 * step:3 * step + 3] + per_rank[1][3 * step:3 * step + 3]
        assert together == list(order[6 * step:6 * step + 6])
    assert dist_utils.rank_indices(23, 3, 5, 1, ranks[1], first_step=2) == per_rank[1][6:]
    assert sorted(dist_utils.shard(5, ranks[0]) + dist_utils.shard(5, ranks[1])) == list(range(5))
