"""One module owns the output folder's layout: its paths, and no other module spells them."""

from __future__ import annotations

import ast
from pathlib import Path

import aarmvs
from aarmvs.io.layout import RESULT_ENTRIES, OutputLayout
from aarmvs.io.reconstruction import read_reconstruction
from aarmvs.synthetic.scene import generate_scene

SRC = Path(aarmvs.__file__).resolve().parent
#: Names that only an output folder has (the scene layout's images/, cams/, pair.txt are io/scene.py's).
OUTPUT_ONLY_NAMES = {"depth_png", "confidence_png", "settings.json", "summary.json", "fused.ply", "log.txt",
                     "index.html"}
#: Files that may spell such a name for another folder's layout.
OTHER_LAYOUTS = {"export/colmap.py"}  # a COLMAP dense workspace has a fused.ply of its own


def test_paths_of_one_view_and_of_the_run(tmp_path: Path) -> None:
    layout = OutputLayout(tmp_path)
    assert layout.depth(24) == tmp_path / "depth" / "00000024.pfm"
    assert layout.confidence(24) == tmp_path / "confidence" / "00000024.pfm"
    assert layout.depth_png(3) == tmp_path / "depth_png" / "00000003.png"
    assert layout.confidence_png(3) == tmp_path / "confidence_png" / "00000003.png"
    assert layout.cam(3) == tmp_path / "cams" / "00000003_cam.txt"
    assert layout.image(3) == tmp_path / "images" / "00000003.png"
    assert layout.mask(3) == tmp_path / "masks" / "00000003.png"
    assert (layout.pairs, layout.settings, layout.summary) == (tmp_path / "pair.txt", tmp_path / "settings.json",
                                                               tmp_path / "summary.json")
    assert (layout.fused_cloud, layout.log, layout.index_page) == (tmp_path / "fused.ply", tmp_path / "log.txt",
                                                                  tmp_path / "index.html")
    assert layout.report == tmp_path / "evaluation" / "report.json" and layout.previous == tmp_path / "previous"
    assert {path.parent for path in layout.error_clouds().values()} == {tmp_path / "evaluation"}
    # What moves to previous/<key>/ when the settings change: every result, never previous/ itself.
    assert "previous" not in RESULT_ENTRIES and {"depth", "fingerprints", "fused.ply", "settings.json", "masks"} <= set(RESULT_ENTRIES)


def test_a_view_is_finished_when_both_maps_and_its_fingerprint_exist(tmp_path: Path) -> None:
    layout = OutputLayout(tmp_path)
    layout.depth(0).parent.mkdir()
    layout.depth(0).write_bytes(b"")
    assert not layout.is_finished(0)
    layout.confidence(0).parent.mkdir()
    layout.confidence(0).write_bytes(b"")
    assert not layout.is_finished(0)  # the fingerprint is written last
    layout.fingerprint(0).parent.mkdir()
    layout.fingerprint(0).write_text("{}")
    assert layout.is_finished(0) and layout.fingerprint(0) == tmp_path / "fingerprints" / "00000000.json"


def test_a_reconstruction_reads_its_maps_from_the_layout(tmp_path: Path) -> None:
    root = generate_scene(tmp_path / "scene", views=3, size=(32, 24), seed=2)
    reconstruction = read_reconstruction(root)
    layout = OutputLayout(root)
    for view_id, view in reconstruction.views.items():
        assert (view.depth_path, view.confidence_path) == (layout.depth(view_id), layout.confidence(view_id))


def test_no_other_module_spells_the_output_folders_names() -> None:
    spelled = []
    for path in sorted(SRC.rglob("*.py")):
        relative = path.relative_to(SRC).as_posix()
        if relative == "io/layout.py" or relative in OTHER_LAYOUTS:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Constant) and node.value in OUTPUT_ONLY_NAMES:
                spelled.append(f"{relative}:{node.lineno} {node.value!r}")
    assert not spelled, "output paths outside aarmvs.io.layout: " + ", ".join(spelled)
