"""Where the shared folder is found: ``AARMVS_SHARED`` first, the checkout's sibling only in a checkout."""

from __future__ import annotations

from pathlib import Path

from aarmvs.shared import SHARED_ENV, checkout_root, shared_candidates, shared_folder
from tests.support import ROOT


def test_the_environment_variable_names_the_folder(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv(SHARED_ENV, str(tmp_path))
    assert shared_candidates("weights") == [tmp_path / "weights"]
    assert shared_folder("data") == tmp_path / "data"


def test_the_checkout_only_where_there_is_one(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.delenv(SHARED_ENV, raising=False)
    assert checkout_root() == ROOT
    assert shared_candidates("data")[0] == ROOT.parent / "shared" / "data"
    installed = tmp_path / "venv" / "lib" / "site-packages" / "aarmvs"
    installed.mkdir(parents=True)
    assert checkout_root(installed) is None
    source = tmp_path / "checkout" / "src" / "aarmvs"
    source.mkdir(parents=True)
    assert checkout_root(source) is None  # no pyproject.toml: not a checkout
    (tmp_path / "checkout" / "pyproject.toml").write_text("")
    assert checkout_root(source) == tmp_path / "checkout"

