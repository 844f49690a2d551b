"""The package's layers: every import in ``src/aarmvs`` (read with ``ast``, function-level ones too) goes
down the order below or stays inside its own part, and docs/architecture.md lists the same order and every
module. This is the one declaration of the order; docs/architecture.md is written from it.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from tests.support import ROOT

PACKAGE = ROOT / "src" / "aarmvs"
ARCHITECTURE = ROOT / "docs" / "architecture.md"

#: The layers, lowest first. A part is a top-level module (``errors`` for ``aarmvs/errors.py``) or package
#: (``pipeline``); ``__init__`` is ``aarmvs/__init__.py`` (the version). A module imports from lower layers
#: and from its own part only: parts of one layer do not import each other.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("errors", "__init__", "limits"),
    ("files",),
    ("shared", "progress", "device"),
    ("distributed",),
    ("geometry",),
    ("io",),
    ("model", "evaluation", "synthetic"),
    ("sfm", "view", "mesh", "export"),
    ("pipeline",),
    ("training",),
    ("cli",),
    ("__main__",),
)

#: Layers inside a part, lowest first, by the same rule (``pipeline.run`` drives depth and fusion).
SUBLAYERS: dict[str, tuple[tuple[str, ...], ...]] = {
    "pipeline": (("depth", "fusion"), ("run",)),
}


def module_name(path: Path) -> str:
    """``src/aarmvs/pipeline/run/plan.py`` -> ``aarmvs.pipeline.run.plan`` (a package: its ``__init__``)."""
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" and len(parts) > 2 else parts)


def imported_modules(source: str, module: str, is_package: bool = False) -> list[tuple[int, str]]:
    """``(line, module)`` of every ``aarmvs`` import in ``source``, relative ones resolved against ``module``."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                package = module.split(".")[: len(module.split(".")) - node.level + is_package]
                base = ".".join(package + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            # ``from aarmvs.pipeline import run`` imports the sub-package: name it when it is one.
            found += [(node.lineno, f"{base}.{alias.name}" if _is_module(f"{base}.{alias.name}") else base)
                      for alias in node.names]
    return [(line, name) for line, name in found if name == "aarmvs" or name.startswith("aarmvs.")]


def _is_module(name: str) -> bool:
    path = PACKAGE.parent.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def part_of(module: str) -> str:
    """The top-level part of a module name: ``aarmvs.io.scene`` -> ``io``, ``aarmvs`` -> ``__init__``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def _index(layers: tuple[tuple[str, ...], ...], name: str) -> int | None:
    return next((index for index, layer in enumerate(layers) if name in layer), None)


def violation(importer: str, imported: str) -> str | None:
    """Why ``importer`` must not import ``imported`` (None when it may)."""
    source, target = part_of(importer), part_of(imported)
    if source == target:
        sublayers = SUBLAYERS.get(source)
        inner_source, inner_target = importer.split(".")[2:3], imported.split(".")[2:3]
        if not sublayers or not inner_source or not inner_target or inner_source == inner_target:
            return None
        low, high = _index(sublayers, inner_target[0]), _index(sublayers, inner_source[0])
        if low is None or high is None or low < high:
            return None
        return f"{source}.{inner_source[0]} imports {source}.{inner_target[0]}, which is not below it"
    low, high = _index(LAYERS, target), _index(LAYERS, source)
    if low is None or high is None:
        return f"{(target if low is None else source)!r} is in no layer (declare it in tests/test_layers.py)"
    if low == high:
        return f"{source} imports {target}, its neighbour in the same layer"
    if low > high:
        return f"{source} imports {target}, which is above it"
    return None


def package_modules() -> list[Path]:
    return sorted(path for path in PACKAGE.rglob("*.py") if "__pycache__" not in path.parts)


def test_no_import_goes_up_or_sideways() -> None:
    problems = []
    for path in package_modules():
        importer = module_name(path)
        for line, imported in imported_modules(path.read_text(), importer, path.name == "__init__.py"):
            why = violation(importer, imported)
            if why:
                problems.append(f"{path.relative_to(ROOT)}:{line}: {why} ({imported})")
    assert not problems, "\n".join(problems)


def test_every_part_has_a_layer() -> None:
    parts = {part_of(module_name(path)) for path in package_modules()}
    declared = {part for layer in LAYERS for part in layer}
    assert parts == declared, (parts - declared, declared - parts)
    for part, sublayers in SUBLAYERS.items():
        inner = {path.relative_to(PACKAGE / part).parts[0].removesuffix(".py") for path in (PACKAGE / part).iterdir()
                 if path.name != "__pycache__" and path.name != "__init__.py"}
        assert inner == {name for layer in sublayers for name in layer}, (part, inner)


@pytest.mark.parametrize(("importer", "source", "bad"), [
    ("aarmvs.sfm.colmap", "from aarmvs.pipeline.run.plan import x", "above it"),
    ("aarmvs.geometry.normals", "def f():\n    import aarmvs.pipeline.fusion.options", "above it"),
    ("aarmvs.view.server", "from aarmvs.mesh.poisson import x", "same layer"),
    ("aarmvs.pipeline.depth.predict", "from ..run import plan", "not below it"),
    ("aarmvs.io.scene", "from aarmvs.errors import x", None),
    ("aarmvs.pipeline.run.plan", "from ..depth.prepare import x", None),
])
def test_the_check_sees_upward_imports(importer: str, source: str, bad: str | None) -> None:
    """The checker on imports written here: an upward, a sideways and a relative one fail, downward ones pass."""
    reasons = [violation(importer, name) for _, name in imported_modules(source, importer)]
    assert len(reasons) == 1
    assert (reasons[0] is None) if bad is None else (bad in (reasons[0] or "")), reasons


def test_architecture_doc_states_this_order_and_every_module() -> None:
    text = ARCHITECTURE.read_text()
    order = re.search(r"<!-- layers -->\n(.*?)<!-- /layers -->", text, re.S)
    assert order, "docs/architecture.md lacks its <!-- layers --> block"
    rows = [line for line in order.group(1).splitlines() if re.match(r"\| \d+ \|", line)]
    written = [tuple(re.findall(r"`([^`]+)`", row.split("|")[2])) for row in rows]
    expected = [tuple(_doc_name(part) for part in layer) for layer in LAYERS]
    assert written == expected, (written, expected)
    missing = [str(path.relative_to(PACKAGE)) for path in package_modules()
               if path.name != "__init__.py" and f"`{path.relative_to(PACKAGE)}`" not in text]
    assert not missing, f"docs/architecture.md does not name: {missing}"


def _doc_name(part: str) -> str:
    if part == "__init__":
        return "__init__.py"
    return f"{part}/" if (PACKAGE / part).is_dir() else f"{part}.py"
