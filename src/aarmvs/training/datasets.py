"""Training samples: one generic dataset over samples, with an adapter per data layout.

A *sample* is a reference view, its source views (image file + camera at the image file's
resolution), the reference ground-truth depth (and optional mask) and the depth range to sweep.
Layout adapters turn a folder into a list of :class:`Sample`; :class:`TrainingSet` loads one
sample at the network resolution:

- images are resized (bicubic with antialiasing, as PIL's default resize in the authors' loader) and
  standardised per channel (``aarmvs.pipeline.depth.prepare.standardize_image``);
- cameras follow the resize (``"mvsnet"`` convention by default, as the released weights expect);
- the depth map is resampled by nearest neighbour when its size differs from the network's;
- the mask is ``depth_min <= depth <= depth_max`` (and the mask file, when the layout has one);
- hypotheses are linear or inverse between ``depth_min`` and ``depth_max``; a reversed copy of every
  sample (the authors' ``both`` option) is optional.

DTU training data (MVSNet's preprocessing): images 640x512, but the cam files' intrinsics are for
the 160x128 depth maps (1/4 of the image; e.g. fx 361.5 vs 1446 at 640x512). The adapter therefore
builds each camera at the image resolution by scaling the file's intrinsics by image/depth size
(the ``"mvsnet"`` convention the preprocessing used), and the default 160x128 input gives back the
file's intrinsics exactly.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch.utils.data import Dataset

from aarmvs.errors import AarmvsError, file_error
from aarmvs.evaluation.depth import resample_nearest
from aarmvs.geometry import hypotheses
from aarmvs.geometry.camera import Camera
from aarmvs.io.cams import read_cam
from aarmvs.io.images import image_size, read_image
from aarmvs.io.pairs import read_pairs
from aarmvs.io.pfm import read_pfm
from aarmvs.io.scene import read_scene
from aarmvs.pipeline.depth.prepare import standardize_image
from aarmvs.synthetic.scene import generate_scene

# The standard DTU splits (MVSNet's lists/dtu/{train,val,test}.txt): 79 / 18 / 22 scans.
DTU_TRAIN_SCANS: tuple[int, ...] = (
    2, 6, 7, 8, 14, 16, 18, 19, 20, 22, 30, 31, 36, 39, 41, 42, 44, 45, 46, 47, 50, 51, 52, 53, 55, 57,
    58, 60, 61, 63, 64, 65, 68, 69, 70, 71, 72, 74, 76, 83, 84, 85, 87, 88, 89, 90, 91, 92, 93, 94, 95,
    96, 97, 98, 99, 100, 101, 102, 103, 104, 105, 107, 108, 109, 111, 112, 113, 115, 116, 119, 120,
    121, 122, 123, 124, 125, 126, 127, 128,
)
DTU_VAL_SCANS: tuple[int, ...] = (3, 5, 17, 21, 28, 35, 37, 38, 40, 43, 56, 59, 66, 67, 82, 86, 106, 117)
DTU_TEST_SCANS: tuple[int, ...] = (
    1, 4, 9, 10, 11, 12, 13, 15, 23, 24, 29, 32, 33, 34, 48, 49, 62, 75, 77, 110, 114, 118,
)
DTU_LIGHTINGS = tuple(range(7))
DTU_DEPTH_MAX_MM = 935.0  # the paper: hypotheses uniformly from 425 mm to 935 mm


@dataclass(frozen=True)
class ViewSource:
    """One input view of a sample: the image file and its camera at that file's resolution."""

    image_path: Path
    camera: Camera


@dataclass(frozen=True)
class Sample:
    """A reference view (first of ``views``) with sources, ground truth and the depth range."""

    name: str
    views: tuple[ViewSource, ...]
    depth_path: Path
    depth_min: float
    depth_max: float
    mask_path: Path | None = None


@dataclass(frozen=True)
class SampleOptions:
    """How a sample becomes network inputs."""

    width: int = 160
    height: int = 128
    num_depth: int = 192
    inverse_depth: bool = False
    reversed_copies: bool = False
    resize_convention: str = "mvsnet"


# The generic dataset ---------------------------------------------------------------------------------
class TrainingSet(Dataset):
    """Samples at the network resolution: dicts of tensors ready for ``AARMVSNet.log_probabilities``.

    Item ``i`` is sample ``i % len(samples)``; with ``reversed_copies`` items from ``len(samples)`` on
    are the same samples with descending hypotheses. Each item holds ``images (V,3,H,W)`` float32,
    ``projections (V,4,4)`` float32 world->pixel, ``depth (H,W)`` float32, ``mask (H,W)`` bool,
    ``depth_values (D,)`` float32 and ``index`` (the item index).
    """

    def __init__(self, samples: Sequence[Sample], options: SampleOptions) -> None:
        if not samples:
            raise AarmvsError("training set: no samples found (check the data folder and the scan list)")
        self.samples = list(samples)
        self.options = options

    def __len__(self) -> int:
        return len(self.samples) * (2 if self.options.reversed_copies else 1)

    def __getitem__(self, index: int) -> dict[str, torch.Tensor]:
        sample = self.samples[index % len(self.samples)]
        reverse = index >= len(self.samples)
        size = (self.options.width, self.options.height)
        images, projections = [], []
        for view in sample.views:
            images.append(load_network_image(view.image_path, size))
            camera = view.camera.resized(size[0], size[1], self.options.resize_convention)
            projections.append(camera.projection)
        depth = load_depth(sample.depth_path, size)
        mask = (depth >= sample.depth_min) & (depth <= sample.depth_max)
        if sample.mask_path is not None:
            mask &= load_mask(sample.mask_path, size)
        values = sweep_values(sample.depth_min, sample.depth_max, self.options.num_depth, self.options.inverse_depth)
        if reverse:
            values = values[::-1].copy()
        return {
            "images": torch.stack(images),
            "projections": torch.from_numpy(np.stack(projections).astype(np.float32)),
            "depth": torch.from_numpy(depth),
            "mask": torch.from_numpy(mask),
            "depth_values": torch.from_numpy(values.astype(np.float32)),
            "index": torch.tensor(index),
        }

    def describe(self, index: int) -> str:
        """The sample name of an item (for logs and error messages)."""
        suffix = " (reversed hypotheses)" if index >= len(self.samples) else ""
        return self.samples[index % len(self.samples)].name + suffix


def sweep_values(depth_min: float, depth_max: float, num_depth: int, inverse_depth: bool) -> np.ndarray:
    """``(D,)`` ascending hypotheses from ``depth_min`` to ``depth_max`` (both included)."""
    if inverse_depth:
        return hypotheses.inverse_depth_hypotheses(depth_min, depth_max, num_depth)
    return hypotheses.linear_hypotheses_between(depth_min, depth_max, num_depth)


def load_network_image(path: Path, size: tuple[int, int]) -> torch.Tensor:
    """``(3, H, W)`` float32: the RGB image resized to ``size`` (bicubic, antialiased), standardised."""
    pixels = torch.from_numpy(np.asarray(read_image(path), dtype=np.float32)).permute(2, 0, 1)
    if (pixels.shape[2], pixels.shape[1]) != size:
        pixels = F.interpolate(pixels[None], size=(size[1], size[0]), mode="bicubic", align_corners=False,
                               antialias=True)[0]
    return torch.from_numpy(standardize_image(pixels.permute(1, 2, 0).numpy())).permute(2, 0, 1).contiguous()


def load_depth(path: Path, size: tuple[int, int]) -> np.ndarray:
    """Ground-truth depth ``(H, W)`` float32 at ``size``; non-finite values become 0 (invalid)."""
    depth = np.asarray(read_pfm(path), dtype=np.float32)
    if depth.ndim != 2:
        raise file_error(path, f"a depth map must have one channel, got shape {depth.shape}")
    depth = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)
    return np.ascontiguousarray(resample_nearest(depth, size))


def load_mask(path: Path, size: tuple[int, int]) -> np.ndarray:
    """A mask image (any non-zero pixel is valid) as ``(H, W)`` bool at ``size``."""
    from PIL import Image

    from aarmvs.io.images import check_pixels

    try:
        with Image.open(path) as image:
            check_pixels(path, *image.size)
            mask = np.asarray(image.convert("L")) > 0
    except (OSError, Image.DecompressionBombError) as error:
        raise file_error(path, f"cannot read mask image ({error})") from None
    return np.ascontiguousarray(resample_nearest(mask, size))


# Name lists ---------------------------------------------------------------------------------------
def parse_name_list(spec: str | None, default: Iterable[str] | None = None) -> list[str] | None:
    """A list file (one name per line) or ``"a,b,c"``; ``None`` gives ``default``."""
    if spec is None:
        return None if default is None else list(default)
    path = Path(spec)
    if path.is_file():
        names = [line.strip() for line in path.read_text().splitlines()]
        names = [name for name in names if name and not name.startswith("#")]
        if not names:
            raise file_error(path, "the list is empty")
        return names
    return [name.strip() for name in spec.split(",") if name.strip()]


def dtu_scan_names(scans: Iterable[int]) -> list[str]:
    """``scanN`` folder names."""
    return [f"scan{scan}" for scan in scans]


# DTU (MVSNet preprocessing) ------------------------------------------------------------------------
_DTU_IMAGE = re.compile(r"rect_(\d{3})_(\d)_r5000\.png$")


def dtu_samples(root: str | Path, scans: Sequence[str] | None, views: int, lightings: Sequence[int] | None,
                depth_min: float | None = None, depth_max: float | None = None) -> list[Sample]:
    """Samples of the DTU training layout, or of a flat folder of its files.

    Full layout: ``Cameras/train/%08d_cam.txt``, ``Cameras/pair.txt``,
    ``Rectified/<scan>_train/rect_%03d_%d_r5000.png`` (1-based view, lighting 0-6),
    ``Depths/<scan>_train/depth_map_%04d.pfm``; ``scans`` defaults to the standard training split.
    Flat layout (e.g. ``shared/data/dtu_train_2view``): the same files in one folder; the pair list is
    ``pair.txt`` when present, else the other views by camera-centre distance. ``depth_max`` defaults
    to 935 mm (the paper), ``depth_min`` to the cam file's (425 mm).
    """
    root = Path(root)
    if not root.is_dir():
        raise file_error(root, "DTU training folder not found")
    if (root / "Cameras").is_dir():
        folders = [(name, root / "Rectified" / f"{name}_train", root / "Depths" / f"{name}_train")
                   for name in (scans if scans is not None else dtu_scan_names(DTU_TRAIN_SCANS))]
        cam_dir, pair_path = root / "Cameras" / "train", root / "Cameras" / "pair.txt"
    else:
        folders = [(root.name, root, root)]
        cam_dir, pair_path = root, root / "pair.txt"
    cams = _read_dtu_cams(cam_dir)
    pairs = _dtu_pairs(pair_path, cams)
    strict = (root / "Cameras").is_dir()  # a full layout must be complete; a flat sample folder need not
    wanted = DTU_LIGHTINGS if lightings is None else tuple(lightings)
    samples: list[Sample] = []
    for name, image_dir, depth_dir in folders:
        if not image_dir.is_dir():
            raise file_error(image_dir, f"images of {name} not found")
        available = _dtu_images(image_dir)
        geometry = None
        for ref, sources in sorted(pairs.items()):
            view_ids = [ref] + list(sources[: views - 1])
            if len(view_ids) < views:
                where = pair_path if pair_path.is_file() else root
                raise AarmvsError(f"{where}: view {ref} has {len(sources)} source views, {views - 1} needed "
                                  f"(lower --num-views)")
            depth_path = depth_dir / f"depth_map_{ref:04d}.pfm"
            for light in wanted:
                keys = [(view + 1, light) for view in view_ids]
                missing = [image_dir / f"rect_{v:03d}_{l}_r5000.png" for v, l in keys if (v, l) not in available]
                missing += [] if depth_path.is_file() else [depth_path]
                if missing:
                    if strict:
                        raise file_error(missing[0], f"missing (needed by {name} view {ref} lighting {light})")
                    continue
                if geometry is None:
                    geometry = _dtu_image_geometry(available[keys[0]], depth_path)
                samples.append(Sample(
                    name=f"{name}/view{ref:02d}/light{light}",
                    views=tuple(ViewSource(available[key], _dtu_camera(cams[view], *geometry))
                                for key, view in zip(keys, view_ids)),
                    depth_path=depth_path,
                    depth_min=float(depth_min if depth_min is not None else cams[ref].depth_min),
                    depth_max=float(depth_max if depth_max is not None else DTU_DEPTH_MAX_MM),
                ))
    if not samples:
        raise AarmvsError(f"{root}: no DTU training samples with {views} views and lightings {list(wanted)}")
    return samples


def _dtu_images(folder: Path) -> dict[tuple[int, int], Path]:
    """``(1-based view, lighting) -> path`` of the rectified images in ``folder``."""
    found = {}
    for path in folder.iterdir():
        match = None if path.name.startswith(".") else _DTU_IMAGE.search(path.name)
        if match:
            found[(int(match.group(1)), int(match.group(2)))] = path
    return found


def _read_dtu_cams(folder: Path) -> dict:
    """``view id -> CamFile`` for every ``%08d_cam.txt`` in ``folder``."""
    cams = {int(path.name[:8]): read_cam(path) for path in sorted(folder.glob("[0-9]" * 8 + "_cam.txt"))}
    if not cams:
        raise file_error(folder, "no %08d_cam.txt camera files")
    return cams


def _dtu_pairs(pair_path: Path, cams: dict) -> dict[int, list[int]]:
    """``ref -> source ids`` from pair.txt, or by camera-centre distance when there is none."""
    if pair_path.is_file():
        return {ref: [src for src, _ in sources] for ref, sources in read_pairs(pair_path).items() if ref in cams}
    centres = {view: -cam.extrinsic[:3, :3].T @ cam.extrinsic[:3, 3] for view, cam in cams.items()}
    return {ref: sorted((v for v in cams if v != ref), key=lambda v: float(np.linalg.norm(centres[v] - centres[ref])))
            for ref in cams}


def _dtu_image_geometry(image_path: Path, depth_path: Path) -> tuple[float, int, int]:
    """``(image width / depth width, image width, image height)``.

    The cam files' intrinsics are at the depth maps' resolution, so the ratio is what they must be
    scaled by to describe the image.
    """
    image_width, image_height = image_size(image_path)
    depth = read_pfm(depth_path)
    scale = image_width / depth.shape[1]
    if not math.isclose(scale, image_height / depth.shape[0], rel_tol=1e-6):
        raise file_error(depth_path, f"depth {depth.shape[1]}x{depth.shape[0]} is not a scaled image "
                                     f"{image_width}x{image_height}")
    return scale, image_width, image_height


def _dtu_camera(cam, scale: float, width: int, height: int) -> Camera:
    """The camera of a ``width x height`` image from a cam file whose intrinsics are at 1/scale of it.

    MVSNet's preprocessing scaled ``fx, fy, cx, cy`` by one factor (the ``"mvsnet"`` convention), so
    the inverse is the same plain multiplication.
    """
    K = np.asarray(cam.intrinsic, dtype=np.float64).copy()
    K[:2] *= scale
    return Camera.from_extrinsic(K, cam.extrinsic, width, height)


# Scenes read by aarmvs.io.scene (BlendedMVS, MVSNet layout with ground truth, synthetic) ------------
BLENDED_DEPTH_DIR = "rendered_depth_maps"
SCENE_DEPTH_DIR = "gt/depth"
SCENE_MASK_DIR = "gt/mask"


def scene_folders(root: str | Path, names: Sequence[str] | None) -> list[Path]:
    """``root`` itself when it is a scene (has ``cams/``), else its scene subfolders (or ``names``)."""
    root = Path(root)
    if not root.is_dir():
        raise file_error(root, "data folder not found")
    if names is not None:
        folders = [root / name for name in names]
        for folder in folders:
            if not folder.is_dir():
                raise file_error(folder, "scene folder not found")
        return folders
    if (root / "cams").is_dir():
        return [root]
    folders = sorted(path for path in root.iterdir() if (path / "cams").is_dir())
    if not folders:
        raise file_error(root, "no scene folders (with cams/) found")
    return folders


def scene_samples(folder: str | Path, views: int, depth_dir: str, mask_dir: str | None = None,
                  depth_min: float | None = None, depth_max: float | None = None,
                  num_depth: int = 192) -> list[Sample]:
    """Samples of one scene read by ``aarmvs.io.scene.read_scene``: every view with a ground-truth
    depth ``<depth_dir>/%08d.pfm`` (and mask ``<mask_dir>/%08d.png``) and enough source views.

    The far end of the sweep is ``depth_max``, else the cam file's depth_max, else
    ``depth_min + interval * (num_depth - 1)`` with the cam file's num_depth (or ``num_depth``).
    """
    folder = Path(folder)
    scene = read_scene(folder)
    samples = []
    for ref in scene.view_ids:
        depth_path = folder / depth_dir / f"{ref:08d}.pfm"
        sources = scene.sources(ref, views - 1)
        if not depth_path.is_file() or len(sources) < views - 1:
            continue
        view = scene.views[ref]
        near = float(depth_min if depth_min is not None else view.depth_min)
        if depth_max is not None:
            far = float(depth_max)
        elif view.depth_max is not None:
            far = float(view.depth_max)
        else:
            far = near + float(view.depth_interval) * ((view.num_depth or num_depth) - 1)
        mask_path = folder / mask_dir / f"{ref:08d}.png" if mask_dir else None
        samples.append(Sample(
            name=f"{folder.name}/view{ref:02d}",
            views=tuple(ViewSource(Path(scene.views[v].image_path), scene.views[v].camera) for v in [ref] + sources),
            depth_path=depth_path,
            depth_min=near,
            depth_max=far,
            mask_path=mask_path if mask_path is not None and mask_path.is_file() else None,
        ))
    return samples


def synthetic_scene_folders(cache_dir: str | Path, scenes: int, views: int, size: Sequence[int],
                            seed: int) -> list[Path]:
    """Generates (once; kept in ``cache_dir``) ``scenes`` synthetic scenes and returns their folders.

    Scene ``k`` uses seed ``seed + k``; the folder name records every generation parameter, so a
    changed parameter never reuses a stale scene.
    """
    cache_dir = Path(cache_dir)
    folders = []
    for k in range(scenes):
        folder = cache_dir / f"synthetic_{size[0]}x{size[1]}_v{views}_s{seed + k}"
        if not (folder / "cams").is_dir():  # generate_scene writes atomically: a folder is complete
            generate_scene(folder, views=views, size=(int(size[0]), int(size[1])), seed=seed + k, overwrite=True)
        folders.append(folder)
    return folders


# From a TrainConfig ----------------------------------------------------------------------------------
def sample_options(config) -> SampleOptions:
    """The :class:`SampleOptions` of a ``TrainConfig`` (``auto`` hypotheses: inverse on BlendedMVS)."""
    inverse = config.hypotheses == "inverse" or (config.hypotheses == "auto" and config.layout == "blended")
    return SampleOptions(width=config.max_size[0], height=config.max_size[1], num_depth=config.num_depths,
                         inverse_depth=inverse, reversed_copies=config.reversed_copies,
                         resize_convention=config.resize_convention)


def layout_samples(config, split: str) -> list[Sample]:
    """The samples of ``split`` ("train" or "val") for the config's layout."""
    root = config.root if split == "train" or config.val_root is None else config.val_root
    names_spec = config.train_list if split == "train" else config.val_list
    if config.layout == "dtu":
        default = dtu_scan_names(DTU_TRAIN_SCANS if split == "train" else DTU_VAL_SCANS)
        lightings = config.lightings if split == "train" else config.val_lightings
        return dtu_samples(root, parse_name_list(names_spec, default), config.num_views, lightings,
                           config.depth_min, config.depth_max)
    if config.layout == "synthetic":
        cache = Path(root) if root else Path(config.out_dir) / "synthetic_data"
        folders = synthetic_scene_folders(cache, config.synthetic_scenes, config.synthetic_views,
                                          config.synthetic_size, config.seed)
    else:
        folders = scene_folders(root, parse_name_list(names_spec))
    depth_dir, mask_dir = ((BLENDED_DEPTH_DIR, None) if config.layout == "blended"
                           else (SCENE_DEPTH_DIR, SCENE_MASK_DIR))
    samples = []
    for folder in folders:
        samples += scene_samples(folder, config.num_views, depth_dir, mask_dir, config.depth_min, config.depth_max,
                                 config.num_depths)
    if not samples:
        raise AarmvsError(f"{root}: no samples with ground-truth depth in {depth_dir}/ and {config.num_views} views")
    return samples


def evenly_spread(samples: Sequence[Sample], limit: int | None) -> list[Sample]:
    """At most ``limit`` samples, evenly spread over the list (all when ``limit`` is None)."""
    if limit is None or limit >= len(samples):
        return list(samples)
    picks = np.linspace(0, len(samples) - 1, limit).round().astype(int)
    return [samples[i] for i in picks]


def build_datasets(config) -> tuple[TrainingSet, TrainingSet | None]:
    """The training set and (when ``config.validation``) the validation set of a ``TrainConfig``."""
    options = sample_options(config)
    train = TrainingSet(layout_samples(config, "train"), options)
    if not config.validation:
        return train, None
    val_options = SampleOptions(**{**options.__dict__, "reversed_copies": False})
    val = TrainingSet(evenly_spread(layout_samples(config, "val"), config.val_max_samples), val_options)
    return train, val
