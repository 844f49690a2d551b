"""Every case of the bad-input matrix (:mod:`tests.cli.bad_inputs`): exit 2, one line naming the file or
option, no traceback, and no output folder written, created or deleted."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.cli.bad_inputs import CASES, WEIGHTS, base_inputs, in_process, make_workspace, run_case

pytestmark = [pytest.mark.weights, pytest.mark.usefixtures("single_thread"),
              pytest.mark.skipif(not WEIGHTS.exists(), reason="needs ../shared/weights/model_dtu_v2.ckpt")]


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> tuple[Path, Path]:
    return base_inputs(tmp_path_factory.mktemp("bad-inputs"))


@pytest.mark.parametrize("case", CASES, ids=[case.name for case in CASES])
def test_bad_input_gives_one_line_and_changes_nothing(case, base, tmp_path: Path) -> None:
    outcome = run_case(case, make_workspace(*base, tmp_path / "ws"), in_process)
    assert outcome.problems() == [], outcome.stderr
