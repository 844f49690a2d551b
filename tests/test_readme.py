"""The README's Python API example runs as written and gives a sensible cloud."""

from __future__ import annotations

import re

import pytest

from tests.support import ROOT, SHARED


def readme_python_blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)


def test_the_readme_has_one_python_example() -> None:
    assert len(readme_python_blocks()) == 1


@pytest.mark.weights
def test_readme_api_example_runs(tmp_path, monkeypatch, capsys) -> None:
    if not (SHARED / "weights" / "model_dtu_v2.ckpt").exists():
        pytest.skip("needs ../shared/weights/model_dtu_v2.ckpt")
    monkeypatch.chdir(tmp_path)
    exec(compile(readme_python_blocks()[0], "README.md", "exec"), {})
    printed = capsys.readouterr().out
    match = re.search(r"(\d+) points, precision ([\d.]+)%, recall ([\d.]+)%", printed)
    assert match, printed
    assert int(match.group(1)) > 1000 and float(match.group(2)) > 80 and (tmp_path / "example" / "fused.ply").is_file()
