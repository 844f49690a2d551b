"""The bad-input matrix: missing or malformed cams, pairs, images, PFM, PLY, weights, options and output
paths, and crafted files for every reader (settings, summaries, training states, safetensors metadata,
PLY headers and clouds, image and .mat sizes, number limits, viewer hosts), each given to the real CLI. Every case must exit with 2 and print one line on stderr that names
the file (or the option), no traceback, and leave the output folder as it was (a finished one unchanged,
a new one not created).

``tests/cli/test_bad_inputs.py`` runs every case in-process; this module run as a script runs them as
subprocesses of the ``aarmvs`` command and prints a table (``python -m tests.cli.bad_inputs``).
"""

from __future__ import annotations

import hashlib
import io
import pickle
import shutil
import sys
import time
from contextlib import redirect_stdout
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from tests.support import SHARED

WEIGHTS = SHARED / "weights" / "model_dtu_v2.ckpt"
TINY = ["--max-size", "64x48", "--num-views", "3", "--num-depths", "8", "--interval-scale", "28", "--device", "cpu",
        "--quiet"]


@dataclass
class Workspace:
    """One case's folder: ``scene`` (a small synthetic scene), ``finished`` (its reconstruction), and room
    for damaged copies."""

    root: Path
    scene: Path
    finished: Path

    def run_args(self, command: str, output: Path | None = None, *extra: str) -> list[str]:
        """``aarmvs COMMAND scene -o OUTPUT`` with the tiny settings and the DTU weights."""
        return [command, str(self.scene), "-o", str(output or self.finished), *TINY, "--weights", str(WEIGHTS),
                *extra]


@dataclass(frozen=True)
class Case:
    """A bad input: ``damage`` changes the workspace and returns the command line and what the error line
    must name (a path or an option)."""

    name: str
    kind: str
    description: str
    damage: Callable[[Workspace], tuple[list[str], str]]


def _rewrite(path: Path, change: Callable[[str], str]) -> None:
    path.write_text(change(path.read_text()))


def _truncate(path: Path, keep: float = 0.5) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])


class RunsACommand:
    """A pickle that runs a shell command when loaded (a crafted checkpoint)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        import os

        return os.system, (f"touch {self.marker}",)


# Cases ---------------------------------------------------------------------------------------------------
def _cam(ws: Workspace, change: Callable[[str], str], command: str = "depth"):
    cam = ws.scene / "cams" / "00000001_cam.txt"
    _rewrite(cam, change)
    return ws.run_args(command, None, "--overwrite"), str(cam)


def _cam_missing(ws: Workspace):
    (ws.scene / "cams" / "00000001_cam.txt").unlink()
    return ws.run_args("reconstruct"), "cams/00000001_cam.txt"


def _nan_focal(text: str) -> str:
    lines = text.splitlines()
    index = lines.index("intrinsic") + 1
    lines[index] = "nan " + " ".join(lines[index].split()[1:])
    return "\n".join(lines) + "\n"


def _pair(ws: Workspace, change: Callable[[str], str] | None):
    pair = ws.scene / "pair.txt"
    if change is None:
        pair.unlink()
    else:
        _rewrite(pair, change)
    return ws.run_args("reconstruct"), str(pair)


def _image(ws: Workspace, change: str):
    image = ws.scene / "images" / "00000001.png"
    if change == "missing":
        image.unlink()
        return ws.run_args("depth", None, "--overwrite"), "view 1"
    if change == "truncated":
        _truncate(image)
    else:
        image.write_text("not an image\n")
    return ws.run_args("depth", None, "--overwrite"), str(image)


def _gt_pfm(ws: Workspace):
    pfm = ws.scene / "gt" / "depth" / "00000001.pfm"
    _truncate(pfm, 0.3)
    return ["evaluate", str(ws.finished), "--gt", str(ws.scene), "-o", str(ws.root / "report"), "--no-plots"], str(pfm)


def _ply(ws: Workspace, which: str):
    if which == "gt":
        ply = ws.scene / "gt" / "points.ply"
        _truncate(ply, 0.4)
        return ["evaluate", str(ws.finished / "fused.ply"), "--gt", str(ply), "-o", str(ws.root / "report")], str(ply)
    ply = ws.finished / "fused.ply"
    ply.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 10\nend_header\n")
    return ["evaluate", str(ply), "--gt", str(ws.scene / "gt" / "points.ply"), "-o", str(ws.root / "report")], str(ply)


def _weights(ws: Workspace, kind: str):
    path = ws.root / "weights.ckpt"
    if kind == "garbage":
        path.write_bytes(b"\x80\x04 not a checkpoint")
    elif kind == "crafted":
        path.write_bytes(pickle.dumps({"model": RunsACommand(ws.root / "code-ran")}, protocol=2))
    elif kind == "wrong-keys":
        import torch
        from safetensors.torch import save_file

        path = ws.root / "weights.safetensors"
        save_file({"feature.conv0.weight": torch.zeros(3), "unknown.bias": torch.zeros(2)}, str(path))
    elif kind == "folder":
        path = ws.root / "a-folder"
        path.mkdir()
    args = ws.run_args("depth", None, "--overwrite")
    args[args.index("--weights") + 1] = str(path)
    return args, str(path)


def _option(command: str, flag: str, value: str, expected: str | None = None):
    def damage(ws: Workspace):
        if command == "train":
            return ["train", "--layout", "synthetic", "--root", str(ws.root / "scenes"), "--out-dir",
                    str(ws.root / "run"), flag, value], flag.lstrip("-").replace("-", "_")
        return ws.run_args(command, ws.root / "fresh", flag, value), expected or flag
    return damage


def _output_is_file(ws: Workspace):
    target = ws.root / "a-file"
    target.write_text("keep\n")
    return ws.run_args("reconstruct", target), str(target)


def _output_under_file(ws: Workspace):
    target = ws.root / "a-file"
    target.write_text("keep\n")
    return ws.run_args("depth", target / "out"), str(target)


def _evaluate_output_is_file(ws: Workspace):
    target = ws.root / "a-file"
    target.write_text("keep\n")
    ply = ws.scene / "gt" / "points.ply"
    return ["evaluate", str(ply), "--gt", str(ply), "-o", str(target)], str(target)


def _middlebury(ws: Workspace, problem: str):
    from aarmvs.io.images import read_image, write_image

    src = ws.root / "middlebury"
    src.mkdir()
    lines = []
    for view_id in range(3):
        name = f"view{view_id}.png"
        write_image(src / name, read_image(ws.scene / "images" / f"{view_id:08d}.png"))
        lines.append(f"{name} 50 0 32 0 50 24 0 0 1 1 0 0 0 1 0 0 0 1 {0.1 * view_id} 0 2")
    if problem == "nan":
        lines[1] = lines[1].replace("view1.png 50", "view1.png nan")
    elif problem == "truncated-image":
        _truncate(src / "view2.png")
    (src / "scene_par.txt").write_text(f"{len(lines)}\n" + "\n".join(lines) + "\n")
    args = ["import", str(src), "-o", str(ws.root / "imported"), "--depth-min", "1", "--depth-max", "3"]
    return args, str(src / "scene_par.txt") + ": line 3" if problem == "nan" else str(src / "view2.png")


def _import_into_a_scene(ws: Workspace):
    _, _ = _middlebury(ws, "none")
    return ["import", str(ws.root / "middlebury"), "-o", str(ws.scene), "--depth-min", "1", "--depth-max", "3"], \
        f"{ws.scene}: holds a finished scene output; pass --overwrite"


def _idr(ws: Workspace, problem: str):
    import numpy as np

    src = ws.root / "idr"
    (src / "image").mkdir(parents=True)
    for view_id in range(2):
        shutil.copy(ws.scene / "images" / f"{view_id:08d}.png", src / "image" / f"{view_id:03d}.png")
    cameras = src / "cameras_sphere.npz"
    if problem == "zip":
        cameras.write_bytes(b"PK\x03\x04 broken")
    else:
        with cameras.open("wb") as handle:
            np.save(handle, np.eye(4))
    return ["import", str(src), "-o", str(ws.root / "imported")], str(cameras)


def _colmap_nan_focal(ws: Workspace):
    src = ws.root / "colmap"
    (src / "images").mkdir(parents=True)
    shutil.copy(ws.scene / "images" / "00000000.png", src / "images" / "view0.png")
    (src / "cameras.txt").write_text("# CAMERA_ID, MODEL, WIDTH, HEIGHT, PARAMS[]\n1 PINHOLE 64 48 nan 50 32 24\n")
    (src / "images.txt").write_text("1 1 0 0 0 0 0 2 1 view0.png\n\n")
    (src / "points3D.txt").write_text("")
    return ["import", str(src), "-o", str(ws.root / "imported"), "--depth-min", "1", "--depth-max", "3"], \
        f"{src}: malformed COLMAP text model"  # pycolmap's reader checks the camera parameters


# Checked before the first write ---------------------------------------------------------------------------
def _rerun(*extra: str):
    """``reconstruct`` into the finished output with one more flag: must fail before touching it."""
    def damage(ws: Workspace):
        flag = next((item for item in extra if item.startswith("--")), "")
        return ws.run_args("reconstruct", None, *extra), flag
    return damage


def _intrinsic(ws: Workspace, column: int, value: str):
    def change(text: str) -> str:
        lines = text.splitlines()
        row = lines.index("intrinsic") + 1
        fields = lines[row].split()
        fields[column] = value
        lines[row] = " ".join(fields)
        return "\n".join(lines) + "\n"
    cam = ws.scene / "cams" / "00000001_cam.txt"
    _rewrite(cam, change)
    return ws.run_args("reconstruct"), str(cam)


def _depth_overflow(ws: Workspace):
    cam = ws.scene / "cams" / "00000001_cam.txt"
    _rewrite(cam, lambda t: t.rsplit("\n", 2)[0] + "\n425 1e38\n")
    return ws.run_args("reconstruct"), str(cam)


def _sixteen_bit(ws: Workspace):
    import numpy as np
    from PIL import Image

    image = ws.scene / "images" / "00000001.png"
    grey = np.asarray(Image.open(image).convert("L")).astype(np.uint16) * 257
    Image.fromarray(grey).save(image)
    return ws.run_args("reconstruct"), str(image)


def _small_masks(ws: Workspace):
    import numpy as np

    from aarmvs.io.images import write_image

    masks = ws.root / "masks"
    for view_id in range(3):
        write_image(masks / f"{view_id:08d}.png", np.full((10, 10), 255, np.uint8))
    return ws.run_args("reconstruct", None, "--masks", str(masks)), str(masks / "00000000.png")


def _truncated_gt_flag(ws: Workspace):
    gt = ws.root / "gt"
    shutil.copytree(ws.scene / "gt", gt)
    _truncate(gt / "points.ply", 0.5)
    return ws.run_args("reconstruct", None, "--gt", str(gt)), str(gt / "points.ply")


def _nan_weights(ws: Workspace):
    import torch

    state = torch.load(WEIGHTS, map_location="cpu", weights_only=True)
    for value in state["model"].values():
        if value.is_floating_point():
            value.fill_(float("nan"))
    path = ws.root / "diverged.ckpt"
    torch.save(state, path)
    args = ws.run_args("reconstruct")
    args[args.index("--weights") + 1] = str(path)
    return args, f"{path}: weights hold NaN or infinite values"


def _foreign_output(ws: Workspace):
    target = ws.root / "fresh"
    target.mkdir()
    (target / "thesis.pdf").write_text("years of work\n")
    return ws.run_args("reconstruct", target), f"{target}: holds no aarmvs output (thesis.pdf)"


def _planted_link(ws: Workspace, name: str):
    victim = ws.root / "a-file"
    victim.write_text("keep\n")
    link = ws.finished / name
    if link.exists():
        link.unlink()
    link.symlink_to(victim)
    return ws.run_args("reconstruct"), f"{link}: is a symbolic link"


def _export_to(ws: Workspace, where: str):
    target = {"itself": ws.finished, "parent": ws.root, "pair": ws.scene / "pair.txt"}[where]
    return ["export", str(ws.finished), "-o", str(target), "--quiet"], f"{target}: "


def _import_into_parent(ws: Workspace):
    source = ws.root / "fresh" / "photos"
    source.mkdir(parents=True)
    for view_id in range(3):
        shutil.copy(ws.scene / "images" / f"{view_id:08d}.png", source / f"IMG_{view_id:04d}.png")
    (ws.root / "fresh" / "notes.txt").write_text("mine\n")
    return ["import", str(source), "-o", str(ws.root / "fresh"), "--overwrite"], \
        f"{ws.root / 'fresh'}: holds an input of this command"


def _synth_here(ws: Workspace):
    return ["synth", str(ws.finished), "--overwrite", "--views", "3", "--size", "64x48"], \
        f"{ws.finished}: holds aarmvs reconstruction output, not scene output"


CHECKED_FIRST = [
    Case("max-size-too-small", "before writing", "--max-size 8x8 (below the network's 8 px after cropping)",
         _rerun("--max-size", "8x8")),
    Case("colormap-unknown", "before writing", "--colormap nope", _rerun("--colormap", "nope")),
    Case("levels-unreachable", "before writing", "--levels 11 on 3 views", _rerun("--levels", "11")),
    Case("cam-tiny-focal", "before writing", "a focal length of 1e-300 px", lambda ws: _intrinsic(ws, 0, "1e-300")),
    Case("cam-huge-skew", "before writing", "a skew of 1e12", lambda ws: _intrinsic(ws, 1, "1e12")),
    Case("cam-depth-overflow", "before writing", "a depth range beyond float32", _depth_overflow),
    Case("image-16-bit", "before writing", "a 16-bit PNG", _sixteen_bit),
    Case("masks-wrong-size", "before writing", "--masks of another size than the images", _small_masks),
    Case("gt-flag-truncated", "before writing", "--gt points cut short (reconstruct)", _truncated_gt_flag),
    Case("weights-nan", "before writing", "weights whose tensors are NaN (a diverged run)", _nan_weights),
    Case("output-foreign", "output folders", "-o holds the user's files", _foreign_output),
    Case("lock-symlink", "output folders", "OUT/.aarmvs.lock is a symlink", lambda ws: _planted_link(ws, ".aarmvs.lock")),
    Case("log-symlink", "output folders", "OUT/log.txt is a symlink", lambda ws: _planted_link(ws, "log.txt")),
    Case("export-onto-itself", "output folders", "export OUT -o OUT", lambda ws: _export_to(ws, "itself")),
    Case("export-into-parent", "output folders", "export -o a folder holding OUT", lambda ws: _export_to(ws, "parent")),
    Case("export-onto-a-file", "output folders", "export -o scene/pair.txt", lambda ws: _export_to(ws, "pair")),
    Case("mesh-onto-the-cloud", "output folders", "mesh OUT -o OUT/fused.ply",
         lambda ws: (["mesh", str(ws.finished), "-o", str(ws.finished / "fused.ply")],
                     f"{ws.finished / 'fused.ply'}: is an input")),
    Case("weights-convert-onto-itself", "output folders", "weights convert X.ckpt X.ckpt",
         lambda ws: (shutil.copy(WEIGHTS, ws.root / "a-file") and
                     ["weights", "convert", str(ws.root / "a-file"), str(ws.root / "a-file")],
                     f"{ws.root / 'a-file'}: is an input")),
    Case("weights-convert-suffix", "output folders", "weights convert X.ckpt Y.ckpt (safetensors bytes)",
         lambda ws: (["weights", "convert", str(WEIGHTS), str(ws.root / "fresh" / "y.ckpt")], "*.safetensors")),
    Case("import-into-parent", "output folders", "import SRC -o PARENT_OF_SRC --overwrite", _import_into_parent),
    Case("synth-over-a-reconstruction", "output folders", "synth OUT --overwrite", _synth_here),
    Case("demo-bad-weights", "before writing", "demo --weights not a checkpoint (before the scene is generated)",
         lambda ws: (ws.root.joinpath("a-file").write_bytes(b"\x80\x04 not a checkpoint") and
                     ["demo", "-o", str(ws.root / "fresh"), "--weights", str(ws.root / "a-file"), "--no-dtu"],
                     str(ws.root / "a-file"))),
]


# Crafted files: each reader given what a hostile or broken tool might write -----------------------------
TRAIN_TINY = ["--layout", "synthetic", "--synthetic-scenes", "1", "--synthetic-views", "3", "--synthetic-size", "32",
              "24", "--num-views", "3", "--max-size", "32x24", "--num-depths", "8", "--batch-size", "1",
              "--epochs", "1", "--num-workers", "0", "--no-validation", "--no-progress"]


def _config(ws: Workspace, change: Callable[[dict], object] | bytes, flags: bool = True):
    """``reconstruct --config F`` where F is the finished run's settings.json, changed (``flags=False``: without
    the tiny settings' flags, which would override the file's values)."""
    import json

    config = ws.root / "settings.json"
    if isinstance(change, bytes):
        config.write_bytes(change)
    else:
        settings = json.loads((ws.finished / "settings.json").read_text())
        changed = change(settings)
        config.write_text(changed if isinstance(changed, str) else json.dumps(settings))
    if not flags:
        return ["reconstruct", str(ws.scene), "-o", str(ws.root / "fresh"), "--config", str(config), "--device", "cpu",
                "--quiet"], "--num-depths must be at most"
    return ws.run_args("reconstruct", ws.root / "fresh", "--config", str(config)), f"{config}: "


def _set(table: str, key: str, value):
    def change(settings: dict) -> None:
        settings[table][key] = value
    return change


def _summary(ws: Workspace, text: str):
    summary = ws.finished / "summary.json"
    summary.write_text(text)
    return ["evaluate", str(ws.finished), "--gt", str(ws.scene), "-o", str(ws.root / "report"), "--no-plots"], \
        f"{summary}: "


def _training_state(ws: Workspace, change: Callable[[dict], object]):
    """``train --resume CHECKPOINT`` whose state.json (written by the trainer's own writer) is changed."""
    import json
    import math

    from aarmvs.training.state import write_state
    from aarmvs.training.trainer import STATE_FORMAT, rng_state

    folder = ws.root / "checkpoint"
    folder.mkdir()
    write_state(folder, {"format": STATE_FORMAT, "epoch": 1, "step_in_epoch": 0, "global_step": 4,
                         "optimizer": {"state": {}, "param_groups": []}, "scaler": {}, "rng": rng_state(),
                         "best": {"mae": math.inf, "epoch": None}, "history": [], "train_log": []})
    state = json.loads((folder / "state.json").read_text())
    changed = change(state)
    (folder / "state.json").write_text(changed if isinstance(changed, str) else json.dumps(state))
    args = ["train", *TRAIN_TINY, "--root", str(ws.root / "scenes"), "--out-dir", str(ws.root / "run"),
            "--resume", str(folder)]
    return args, f"{folder / 'state.json'}: "


def _state_set(*keys, value=None, delete: bool = False):
    def change(state: dict) -> None:
        target = state
        for key in keys[:-1]:
            target = target[key]
        if delete:
            del target[keys[-1]]
        else:
            target[keys[-1]] = value
    return change


def _safetensors_metadata(ws: Workspace, config_text: str):
    """``weights info`` on a safetensors file whose network-config metadata is ``config_text``."""
    import torch
    from safetensors.torch import save_file

    path = ws.root / "weights.safetensors"
    save_file({"feature.conv0.weight": torch.zeros(3)}, str(path), metadata={"aarmvs_network_config": config_text})
    return ["weights", "info", str(path)], f"{path} (metadata aarmvs_network_config): "


def _weights_info_pickle(ws: Workspace):
    """A pickle calling ``builtins.eval``: refused in our words, never torch's advice to turn weights_only off."""
    path = ws.root / "eval.ckpt"
    path.write_bytes(pickle.dumps({"model": CallsEval()}, protocol=2))
    return ["weights", "info", str(path)], f"{path}: not a readable PyTorch checkpoint (it calls the Python object"


class CallsEval:
    def __reduce__(self):
        import builtins

        return builtins.eval, ("1 + 1",)


def _text_checkpoint(ws: Workspace):
    path = ws.root / "notes.ckpt"
    path.write_text("this is a text file, not weights\n")
    args = ws.run_args("depth", None, "--overwrite")
    args[args.index("--weights") + 1] = str(path)
    return args, f"{path}: not a readable PyTorch checkpoint (neither a zip archive nor a pickle)"


def _cloud_file(ws: Workspace, header: bytes, body: bytes = b""):
    ply = ws.finished / "fused.ply"
    ply.write_bytes(header + body)
    return ["evaluate", str(ply), "--gt", str(ws.scene / "gt" / "points.ply"), "-o", str(ws.root / "report")], \
        f"{ply}: "


def _bad_cloud(ws: Workspace, command: str, points, normals=None):
    """The finished run's fused.ply replaced by ``points`` (and ``normals``), given to ``command``."""
    import numpy as np

    from aarmvs.io.ply import write_ply

    points = np.asarray(points, dtype=np.float32)
    if normals is None:
        normals = np.tile(np.float32([0, 0, 1]), (len(points), 1))
    ply = ws.finished / "fused.ply"
    write_ply(ply, points, normals=np.asarray(normals, np.float32))
    commands = {
        "mesh": ["mesh", str(ws.finished), "-o", str(ws.root / "fresh" / "mesh.ply"), "--quiet"],
        "export": ["export", str(ws.finished), "--format", "colmap", "-o", str(ws.root / "fresh"), "--quiet"],
        "view": ["view", str(ws.finished), "--port", "1"],
        "evaluate": ["evaluate", str(ply), "--gt", str(ws.scene / "gt" / "points.ply"), "-o", str(ws.root / "report")],
    }
    return commands[command], f"{ply}: "


def _nan_points():
    import numpy as np

    points = np.random.default_rng(0).random((500, 3))
    points[7] = np.nan
    return points


def _spread_points(count: int = 500):
    import numpy as np

    return np.random.default_rng(0).random((count, 3))


def _image_bomb(ws: Workspace):
    """A PNG whose header claims 100000 x 100000 pixels (a few hundred bytes on disk)."""
    from tests.support import write_png_header_only

    image = write_png_header_only(ws.scene / "images" / "00000001.png", 100_000, 100_000)
    return ws.run_args("depth", None, "--overwrite"), f"{image}: the image is 100000x100000"


def _dtu_mat(ws: Workspace):
    """A DTU observation mask cut in half."""
    import numpy as np
    from scipy.io import savemat

    mask, plane = ws.root / "ObsMask1_10.mat", ws.root / "Plane1.mat"
    savemat(mask, {"ObsMask": np.ones((20, 20, 20), bool), "BB": np.zeros((2, 3)), "Res": np.array([[1.0]])})
    savemat(plane, {"P": np.array([[0.0], [0.0], [1.0], [0.0]])})
    _truncate(mask)
    ply = ws.scene / "gt" / "points.ply"
    return ["evaluate", str(ws.finished / "fused.ply"), "--gt", str(ply), "--dtu-mask", str(mask), "--dtu-plane",
            str(plane), "-o", str(ws.root / "report")], f"{mask}: "


def _crop_file(ws: Workspace):
    import json

    crop = ws.root / "crop.json"
    crop.write_text(json.dumps({"axis_min": "low", "axis_max": 1, "orthogonal_axis": "Z",
                                "bounding_polygon": [[0, 0, 0], [1, 0, 0], [1, 1, 0]]}))
    ply = ws.scene / "gt" / "points.ply"
    return ["evaluate", str(ply), "--gt", str(ply), "--tanks-crop", str(crop), "--tanks-scene", "Barn", "-o",
            str(ws.root / "report")], f"{crop}: field axis_min: expected a number"


def _weights_sidecar(ws: Workspace):
    """An aarmvs safetensors file without config metadata, whose JSON sidecar is a list."""
    import torch
    from safetensors.torch import save_file

    path = ws.root / "weights.safetensors"
    save_file({"feature.conv0.weight": torch.zeros(3)}, str(path))
    path.with_suffix(".json").write_text("[1, 2]")
    return ["weights", "info", str(path)], f"{path.with_suffix('.json')}: the weights sidecar must be a JSON object"


def _stray_settings(ws: Workspace):
    """The finished run's settings.json made unreadable: evaluate's page shows it, so it stops first."""
    settings = ws.finished / "settings.json"
    settings.write_bytes(b"\xff\xfe\x00binary")
    return ["evaluate", str(ws.finished), "--gt", str(ws.scene), "-o", str(ws.root / "report"), "--no-plots"], \
        f"{settings}: settings.json is not UTF-8 text"


def _nested(depth: int) -> str:
    return "[" * depth + "]" * depth


CRAFTED = [
    Case("config-num-depths-text", "crafted config", 'settings.json with num_depths "many"',
         lambda ws: _config(ws, _set("depth", "num_depths", "many"))),
    Case("config-max-size-short", "crafted config", "max_size [64]", lambda ws: _config(ws, _set("depth", "max_size", [64]))),
    Case("config-interval-text", "crafted config", 'interval_scale "x"',
         lambda ws: _config(ws, _set("depth", "interval_scale", "x"))),
    Case("config-interval-inf", "crafted config", "interval_scale 1e999 (infinity)",
         lambda ws: _config(ws, lambda s: json_text(s).replace('"interval_scale": 28.0', '"interval_scale": 1e999'))),
    Case("config-huge-integer", "crafted config", "a 400-digit num_depths",
         lambda ws: _config(ws, _set("depth", "num_depths", 10**400))),
    Case("config-too-many-depths", "crafted config", "num_depths 10^9 (past the documented maximum)",
         lambda ws: _config(ws, _set("depth", "num_depths", 10**9), flags=False)),
    Case("config-binary", "crafted config", "a binary file as --config", lambda ws: _config(ws, b"\x89\xff\x00\x01" * 64)),
    Case("config-deep", "crafted config", "100000 nested lists", lambda ws: _config(ws, lambda s: _nested(100_000))),
    Case("config-unknown-field", "crafted config", "a field no options have",
         lambda ws: _config(ws, _set("fusion", "confidence", 0.3))),
    Case("summary-list", "crafted summary", "summary.json is a JSON list", lambda ws: _summary(ws, "[1, 2]")),
    Case("summary-points-text", "crafted summary", 'summary.json points "many"',
         lambda ws: _summary(ws, '{"points": "many"}')),
    Case("summary-seconds-list", "crafted summary", "summary.json seconds as a list",
         lambda ws: _summary(ws, '{"seconds": [1, 2]}')),
    Case("settings-binary", "crafted summary", "settings.json of the run is binary (evaluate's page)", _stray_settings),
    Case("state-epoch-text", "crafted state", 'state.json epoch "one"', lambda ws: _training_state(ws, _state_set("epoch", value="one"))),
    Case("state-epoch-negative", "crafted state", "state.json epoch -3", lambda ws: _training_state(ws, _state_set("epoch", value=-3))),
    Case("state-rng-int", "crafted state", "the rng state is an integer", lambda ws: _training_state(ws, _state_set("rng", value=5))),
    Case("state-rng-missing", "crafted state", "no rng state", lambda ws: _training_state(ws, _state_set("rng", delete=True))),
    Case("state-dtype", "crafted state", "an array dtype nosuchtype",
         lambda ws: _training_state(ws, _state_set("rng", "torch", "dtype", value="nosuchtype"))),
    Case("state-tuple-not-list", "crafted state", "a $tuple entry that is not a list",
         lambda ws: _training_state(ws, _state_set("rng", "python", value={"$tuple": 7}))),
    Case("state-history-text", "crafted state", "history as a string",
         lambda ws: _training_state(ws, _state_set("history", value="long"))),
    Case("state-best-text", "crafted state", "best as a string", lambda ws: _training_state(ws, _state_set("best", value="x"))),
    Case("state-deep", "crafted state", "100000 nested lists as history",
         lambda ws: _training_state(ws, lambda s: json_text(s).replace('"history": []', '"history": ' + _nested(100_000)))),
    Case("metadata-not-json", "crafted weights", "safetensors metadata config that is not JSON",
         lambda ws: _safetensors_metadata(ws, "{not json")),
    Case("metadata-list", "crafted weights", "safetensors metadata config that is a list",
         lambda ws: _safetensors_metadata(ws, "[1]")),
    Case("metadata-wrong-type", "crafted weights", "safetensors metadata config layout 5",
         lambda ws: _safetensors_metadata(ws, '{"layout": 5}')),
    Case("weights-sidecar-list", "crafted weights", "the weights' JSON sidecar is a list", _weights_sidecar),
    Case("weights-info-eval", "crafted weights", "weights info on a pickle calling builtins.eval", _weights_info_pickle),
    Case("weights-text-file", "crafted weights", "a text file as --weights", _text_checkpoint),
    Case("ply-huge-count", "crafted PLY", "a header claiming 9,999,999,999 vertices",
         lambda ws: _cloud_file(ws, b"ply\nformat binary_little_endian 1.0\nelement vertex 9999999999\nproperty float x\n"
                                    b"property float y\nproperty float z\nend_header\n", b"\0" * 120)),
    Case("ply-duplicate-property", "crafted PLY", "property x declared twice",
         lambda ws: _cloud_file(ws, b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\n"
                                    b"property float x\nproperty float z\nend_header\n", b"\0" * 12)),
    Case("ply-missing-property", "crafted PLY", "no z property",
         lambda ws: _cloud_file(ws, b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\n"
                                    b"property float y\nend_header\n", b"\0" * 8)),
    Case("ply-empty-evaluate", "crafted PLY", "an empty cloud (evaluate)", lambda ws: _bad_cloud(ws, "evaluate", [])),
    Case("mesh-nan", "crafted PLY", "mesh of a cloud with a NaN point", lambda ws: _bad_cloud(ws, "mesh", _nan_points())),
    Case("mesh-identical", "crafted PLY", "mesh of 500 identical points",
         lambda ws: _bad_cloud(ws, "mesh", [[1.0, 2.0, 3.0]] * 500)),
    Case("mesh-zero-normals", "crafted PLY", "mesh of points with zero normals",
         lambda ws: _bad_cloud(ws, "mesh", _spread_points(), [[0.0, 0.0, 0.0]] * 500)),
    Case("mesh-empty", "crafted PLY", "mesh of an empty cloud", lambda ws: _bad_cloud(ws, "mesh", [])),
    Case("export-empty", "crafted PLY", "export of an empty cloud", lambda ws: _bad_cloud(ws, "export", [])),
    Case("export-nan", "crafted PLY", "export of a cloud with a NaN point", lambda ws: _bad_cloud(ws, "export", _nan_points())),
    Case("view-nan", "crafted PLY", "view of a cloud with a NaN point", lambda ws: _bad_cloud(ws, "view", _nan_points())),
    Case("image-bomb", "crafted image", "a PNG whose header says 100000x100000", _image_bomb),
    Case("dtu-mat-truncated", "crafted .mat", "a DTU ObsMask .mat cut in half", _dtu_mat),
    Case("tanks-crop-text", "crafted JSON", "a crop file whose axis_min is text", _crop_file),
    Case("limit-num-depths", "limits", "--num-depths 1000000000", _option("depth", "--num-depths", "1000000000")),
    Case("limit-curve-stretch", "limits", "--tanks-curve-stretch 1e9",
         lambda ws: (["evaluate", str(ws.scene / "gt" / "points.ply"), "--gt", str(ws.scene / "gt" / "points.ply"),
                      "--tanks-scene", "Barn", "--tanks-curve-stretch", "1e9", "-o", str(ws.root / "report")],
                     "curve_stretch 1e+09")),
    Case("ids-reversed-reconstruct", "limits", "reconstruct --ref-views 2-0", _option("reconstruct", "--ref-views", "2-0")),
    Case("ids-reversed-depth", "limits", "depth --ref-views 2-0", _option("depth", "--ref-views", "2-0")),
    Case("ids-empty", "limits", "depth --ref-views ,", _option("depth", "--ref-views", ",")),
    Case("view-bad-host", "viewer", "view --host 999.1.1.1 (not an IP address)",
         lambda ws: (["view", str(ws.finished), "--host", "999.1.1.1"], "--host '999.1.1.1': not an IP address")),
    Case("view-foreign-host", "viewer", "view --host 192.0.2.1 (not this machine's)",
         lambda ws: (["view", str(ws.finished), "--host", "192.0.2.1"], "--host '192.0.2.1': cannot listen")),
]


def json_text(settings: dict) -> str:
    import json

    return json.dumps(settings)


CASES = [
    Case("cam-missing", "cams", "a view's cam file is missing", _cam_missing),
    Case("cam-garbage", "cams", "a cam file holds no camera", lambda ws: _cam(ws, lambda t: "hello\n")),
    Case("cam-truncated", "cams", "a cam file cut in the intrinsic block", lambda ws: _cam(ws, lambda t: t[: len(t) * 2 // 3])),
    Case("cam-nan-focal", "cams", "a focal length is nan", lambda ws: _cam(ws, _nan_focal)),
    Case("cam-negative-depth", "cams", "depth_min is negative",
         lambda ws: _cam(ws, lambda t: t.rsplit("\n", 2)[0] + "\n-5 2.5\n")),
    Case("pair-missing", "pairs", "no pair.txt", lambda ws: _pair(ws, None)),
    Case("pair-unknown-view", "pairs", "a source view that does not exist",
         lambda ws: _pair(ws, lambda t: "3\n0\n2 7 100.0 1 50.0\n1\n2 0 100.0 2 50.0\n2\n2 0 100.0 1 50.0\n")),
    Case("pair-bad-count", "pairs", "the first line is not a count", lambda ws: _pair(ws, lambda t: "x" + t)),
    Case("pair-truncated", "pairs", "the last source line is missing",
         lambda ws: _pair(ws, lambda t: "\n".join(t.splitlines()[:-1]) + "\n")),
    Case("image-missing", "images", "a view's image is missing", lambda ws: _image(ws, "missing")),
    Case("image-truncated", "images", "a PNG cut in half", lambda ws: _image(ws, "truncated")),
    Case("image-text", "images", "a text file named .png", lambda ws: _image(ws, "text")),
    Case("pfm-truncated-gt", "PFM", "a ground-truth depth map cut short (evaluate)", _gt_pfm),
    Case("ply-truncated-gt", "PLY", "ground-truth points cut short (evaluate)", lambda ws: _ply(ws, "gt")),
    Case("ply-header-only", "PLY", "a fused cloud whose header promises 10 points (evaluate)",
         lambda ws: _ply(ws, "pred")),
    Case("weights-missing", "weights", "--weights names no file", lambda ws: _weights(ws, "missing")),
    Case("weights-garbage", "weights", "--weights is not a checkpoint", lambda ws: _weights(ws, "garbage")),
    Case("weights-crafted", "weights", "--weights is a pickle that runs a command", lambda ws: _weights(ws, "crafted")),
    Case("weights-wrong-keys", "weights", "safetensors with keys of another network",
         lambda ws: _weights(ws, "wrong-keys")),
    Case("weights-folder", "weights", "--weights is a folder without model.safetensors",
         lambda ws: _weights(ws, "folder")),
    Case("option-num-views", "options", "--num-views 1", _option("depth", "--num-views", "1")),
    Case("option-num-depths", "options", "--num-depths 1", _option("reconstruct", "--num-depths", "1")),
    Case("option-interval-scale", "options", "--interval-scale -1", _option("depth", "--interval-scale", "-1")),
    Case("option-confidence", "options", "--confidence 2", _option("reconstruct", "--confidence", "2")),
    Case("option-eval-fraction", "options", "--eval-fraction 0", _option("reconstruct", "--eval-fraction", "0")),
    Case("option-ref-views", "options", "--ref-views 99 (not in the scene)", _option("depth", "--ref-views", "99", "reference view(s) [99]")),
    Case("option-train-lr", "options", "train --lr nan", _option("train", "--lr", "nan")),
    Case("output-is-file", "output paths", "-o names a file", _output_is_file),
    Case("output-under-file", "output paths", "-o is inside a file", _output_under_file),
    Case("report-is-file", "output paths", "evaluate -o names a file", _evaluate_output_is_file),
    Case("output-is-the-scene", "output paths", "-o is the scene folder itself",
         lambda ws: (ws.run_args("depth", ws.scene), f"{ws.scene}: is an input of this command")),
    Case("import-middlebury-nan", "import", "a Middlebury focal length is nan", lambda ws: _middlebury(ws, "nan")),
    Case("import-truncated-png", "import", "an imported PNG cut in half", lambda ws: _middlebury(ws, "truncated-image")),
    Case("import-idr-broken-zip", "import", "cameras_sphere.npz is a broken zip", lambda ws: _idr(ws, "zip")),
    Case("import-idr-npy", "import", "cameras_sphere.npz is a plain .npy", lambda ws: _idr(ws, "npy")),
    Case("import-colmap-nan", "import", "a COLMAP camera's focal length is nan", _colmap_nan_focal),
    Case("import-over-a-scene", "import", "-o is a non-empty folder (no --overwrite)", _import_into_a_scene),
    *CHECKED_FIRST,
    *CRAFTED,
]


# Running -------------------------------------------------------------------------------------------------


def snapshot(folder: Path) -> dict[str, str] | None:
    """``relative path -> sha256`` of every file under ``folder``, the run log too (None when it does not exist)."""
    if not folder.exists():
        return None
    if folder.is_file():
        return {"": hashlib.sha256(folder.read_bytes()).hexdigest()}
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file() or p.is_symlink()}


def make_workspace(base_scene: Path, base_finished: Path, root: Path) -> Workspace:
    root.mkdir(parents=True)
    scene, finished = root / "scene", root / "finished"
    shutil.copytree(base_scene, scene)
    shutil.copytree(base_finished, finished)
    return Workspace(root, scene, finished)


@dataclass
class Outcome:
    code: int
    stderr: str
    expected: str
    changed: list[str]

    def problems(self) -> list[str]:
        """What is wrong with this outcome (empty when the case passed)."""
        lines = self.stderr.strip().splitlines()
        found = []
        if self.code != 2:
            found.append(f"exit {self.code}, not 2")
        if len(lines) != 1:
            found.append(f"{len(lines)} lines on stderr")
        if "Traceback" in self.stderr:
            found.append("a traceback")
        if self.expected not in self.stderr:
            found.append(f"the message does not name {self.expected!r}")
        found.extend(f"changed {name}" for name in self.changed)
        return found


def run_case(case: Case, ws: Workspace, runner: Callable[[list[str]], tuple[int, str]]) -> Outcome:
    """Damages ``ws``, runs the command with ``runner`` and compares every output folder before and after."""
    args, expected = case.damage(ws)
    watched = [ws.finished, ws.scene, ws.root / "fresh", ws.root / "report", ws.root / "imported", ws.root / "run",
               ws.root / "a-file", ws.root / "checkpoint"]
    before = {path: snapshot(path) for path in watched}
    code, stderr = runner(args)
    changed = [str(path.relative_to(ws.root)) for path in watched if snapshot(path) != before[path]]
    if (ws.root / "code-ran").exists():
        changed.append("code-ran (the crafted pickle ran its command)")
    return Outcome(code, stderr, expected, changed)


def in_process(args: list[str]) -> tuple[int, str]:
    """Runs ``aarmvs ARGS`` in this process (``aarmvs.cli.main``); returns the exit code and stderr."""
    from tests.support import run_aarmvs_here

    result = run_aarmvs_here(*args)
    return result.returncode, result.stderr


def as_subprocess(args: list[str]) -> tuple[int, str]:
    """Runs the ``aarmvs`` command as a separate process."""
    from tests.support import run_aarmvs

    result = run_aarmvs(*args)
    return result.returncode, result.stderr


def base_inputs(root: Path) -> tuple[Path, Path]:
    """The synthetic scene (3 views, 64x48, with ground truth) and its finished reconstruction."""
    from aarmvs.cli import main
    from aarmvs.synthetic.scene import generate_scene

    scene = generate_scene(root / "scene", views=3, size=(64, 48), seed=5)
    finished = root / "finished"
    code = main(["reconstruct", str(scene), "-o", str(finished), *TINY, "--weights", str(WEIGHTS), "--no-eval-plots"])
    assert code == 0, "the base reconstruction failed"
    return scene, finished


def main() -> int:
    """Runs every case through the ``aarmvs`` command; prints one row per case; exit 1 if any failed."""
    import tempfile

    with tempfile.TemporaryDirectory() as folder:
        root = Path(folder)
        with redirect_stdout(io.StringIO()):
            scene, finished = base_inputs(root / "base")
        failures = 0
        print(f"{'case':<24} {'kind':<13} {'s':>5}  result")
        for case in CASES:
            start = time.perf_counter()
            outcome = run_case(case, make_workspace(scene, finished, root / case.name), as_subprocess)
            problems = outcome.problems()
            failures += bool(problems)
            line = outcome.stderr.strip().splitlines()[-1] if outcome.stderr.strip() else ""
            verdict = "FAIL: " + "; ".join(problems) if problems else "ok: " + line[:110]
            print(f"{case.name:<24} {case.kind:<13} {time.perf_counter() - start:5.1f}  {verdict}", flush=True)
        print(f"{len(CASES) - failures} of {len(CASES)} cases passed")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
