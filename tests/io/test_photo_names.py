"""The user's photo names of a reconstruction's views: read from sfm.json, shown in the report and viewer."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from aarmvs.errors import AarmvsError
from aarmvs.io.photo_names import mapping_line, photo_names, view_label


def _sfm_record(names: list[str]) -> str:
    views = [[view, name, 400.0, 900.0] for view, name in enumerate(names)]
    return json.dumps({"views": views, "views_columns": ["id", "photo", "depth_min", "depth_max"]})


def test_names_come_from_the_sfm_scene_of_a_reconstruction_or_of_a_scene(tmp_path: Path) -> None:
    assert photo_names(tmp_path) == {}
    (tmp_path / "sfm_scene").mkdir()
    (tmp_path / "sfm_scene" / "sfm.json").write_text(_sfm_record(["000010.png", "000011.png"]))
    assert photo_names(tmp_path) == {0: "000010.png", 1: "000011.png"}
    assert photo_names(tmp_path / "sfm_scene") == {0: "000010.png", 1: "000011.png"}
    assert view_label(1, photo_names(tmp_path)) == "000011.png (view 1)" and view_label(5, {}) == "view 5"
    many = {view: f"IMG_{view}.JPG" for view in range(49)}
    line = mapping_line(many, "summary.json", ".png")
    assert line.startswith("files by photo: 00000000.png = IMG_0.JPG, ") and "..., 00000048.png = IMG_48.JPG" in line
    (tmp_path / "sfm_scene" / "sfm.json").write_text('{"views": [[0]]}')
    with pytest.raises(AarmvsError, match="sfm.json: not a readable sfm.json"):
        photo_names(tmp_path)


@pytest.mark.slow
def test_the_report_viewer_and_export_name_the_photos(fast_reconstruction, tmp_path: Path) -> None:
    from aarmvs.export.colmap import PHOTOS_FILE, export_colmap
    from aarmvs.io.reconstruction import read_reconstruction
    from aarmvs.view.html_report import render_index

    folder = tmp_path / "photos"
    shutil.copytree(fast_reconstruction.output, folder)
    views = sorted(read_reconstruction(folder).views)
    (folder / "sfm_scene").mkdir()
    (folder / "sfm_scene" / "sfm.json").write_text(_sfm_record([f"DSC_{100 + v}.JPG" for v in views]))
    reconstruction = read_reconstruction(folder)
    assert [reconstruction.views[v].label for v in views] == [f"DSC_{100 + v}.JPG" for v in views]
    assert reconstruction.views[views[0]].name == f"{views[0]:08d}"  # files keep the view numbers
    page = render_index(folder)
    assert all(f"DSC_{100 + v}.JPG (view {v})" in page for v in views)
    result = export_colmap(folder, tmp_path / "workspace", show_progress=False)
    lines = (tmp_path / "workspace" / PHOTOS_FILE).read_text().splitlines()
    assert lines[0] == f"{views[0]:08d}.png DSC_{100 + views[0]}.JPG" and len(lines) == len(views)
    assert result.photos == {v: f"DSC_{100 + v}.JPG" for v in views}
