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


def test_a_hidden_stray_in_the_depth_folder_stops_no_run(base, tmp_path: Path) -> None:
    """Another tool's hidden file named like a view (``.00000001.ab12cd.tmp.pfm``, not this tool's temporary
    pattern) is ignored: the rerun resumes and evaluates, and the stray is left alone."""
    from aarmvs.io.pfm import read_pfm

    ws = make_workspace(*base, tmp_path / "ws")
    stray = ws.finished / "depth" / ".00000001.ab12cd.tmp.pfm"
    stray.write_bytes((ws.finished / "depth" / "00000002.pfm").read_bytes())
    code, stderr = in_process(ws.run_args("reconstruct", None, "--no-eval-plots"))  # the plots are not the subject
    assert code == 0, stderr
    assert stray.is_file() and read_pfm(stray).shape == read_pfm(ws.finished / "depth" / "00000001.pfm").shape
