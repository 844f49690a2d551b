"""``OUT/index.html`` of a reconstructed generated scene: every link resolves, every picture loads in Chromium."""

from __future__ import annotations

import json
import re
from html.parser import HTMLParser
from pathlib import Path

import pytest

from aarmvs.cli import main
from aarmvs.pipeline.run.reconstruct import ReconstructSummary
from aarmvs.view.html_report import closing_lines, write_index
from tests.view.test_viewer import CHROMIUM


class _Links(HTMLParser):
    def __init__(self) -> None:
        super().__init__()
        self.images: list[str] = []
        self.links: list[str] = []

    def handle_starttag(self, tag, attrs) -> None:
        attrs = dict(attrs)
        if tag == "img":
            self.images.append(attrs["src"])
        elif tag == "a":
            self.links.append(attrs["href"])


def _parse(page: Path) -> _Links:
    parser = _Links()
    parser.feed(page.read_text())
    return parser


@pytest.mark.slow
def test_reconstruct_writes_a_page_of_every_view_and_the_evaluation(fast_reconstruction) -> None:
    out = fast_reconstruction.output
    page = out / "index.html"
    parsed = _parse(page)
    local = [link for link in parsed.links + parsed.images if not link.startswith("http")]
    assert local and all((out / link).is_file() for link in local)
    for folder in ("images", "depth_png", "confidence_png", "masks"):
        assert sum(src.startswith(f"{folder}/") for src in parsed.images) == 5, folder
    assert sum(src.startswith("evaluation/plots/") for src in parsed.images) >= 3
    text = page.read_text()
    precision = json.loads((out / "evaluation" / "report.json").read_text())["point_cloud"]["metrics"]["precision"]
    assert f"{100 * precision:.2f} %" in text and f"aarmvs view {out}" in text
    assert not list(out.glob(".index*"))  # no temporary left beside it


@pytest.mark.slow
def test_every_picture_of_the_page_loads_in_chromium(fast_reconstruction) -> None:
    playwright = pytest.importorskip("playwright.sync_api", reason="pip install 'aarmvs[view]'")
    if not Path(CHROMIUM).is_file():
        pytest.skip("apt-get install -y chromium-headless-shell")
    with playwright.sync_playwright() as driver:
        browser = driver.chromium.launch(executable_path=CHROMIUM)
        page = browser.new_page()
        page.goto((fast_reconstruction.output / "index.html").as_uri())
        page.wait_for_load_state("load")
        page.evaluate("Promise.all([...document.images].map(i => { i.loading = 'eager'; return i.decode(); }))")
        widths = page.evaluate("[...document.images].map(i => i.naturalWidth)")
        title = page.title()
        browser.close()
    assert len(widths) >= 23 and min(widths) > 0 and title == "aarmvs: out"


@pytest.mark.slow
def test_evaluate_writes_its_page_into_its_report_folder_only(fast_reconstruction, tmp_path: Path, capsys) -> None:
    import shutil

    out = tmp_path / "out"
    shutil.copytree(fast_reconstruction.output, out)
    (out / "index.html").unlink()
    report = tmp_path / "report"
    assert main(["evaluate", str(out), "--gt", str(fast_reconstruction.scene / "gt"), "-o", str(report), "--no-ply",
                 "--view-plots", "1", "--threshold", "6"]) == 0
    assert f"HTML report: {report / 'index.html'}" in capsys.readouterr().out
    assert not (out / "index.html").exists()  # evaluate writes only under -o
    parsed = _parse(report / "index.html")
    plots = [src for src in parsed.images if "plots/" in src]
    assert plots and all(src.startswith("plots/") and (report / src).is_file() for src in plots)


def test_closing_lines_say_what_to_open_and_with_what(tmp_path: Path) -> None:
    (tmp_path / "fused.ply").write_bytes(b"")
    summary = ReconstructSummary(tmp_path, 2, 2, 0, 10, {"depth": 1.0}, tmp_path / "fused.ply", tmp_path / "depth_png")
    last = summary.describe().splitlines()[-4:]
    assert last == closing_lines(tmp_path)
    assert re.search(r"index\.html$", last[0]) and f"aarmvs view {tmp_path}" in last[1]
    assert "MeshLab, CloudCompare and Open3D" in last[2] and "aarmvs export" in last[3]
    assert write_index(tmp_path).read_text().count("<li>") == 4
