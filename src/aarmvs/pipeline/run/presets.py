"""Named settings for ``aarmvs reconstruct --preset``; every value can be overridden by a flag.

The presets are named by what they trade; the authors' benchmark settings keep their dataset names
(``accurate`` is ``dtu``, ``balanced`` is ``general``; both names work). ``--help`` prints the table
below as :func:`preset_table` builds it from the settings themselves.

| preset | trades | input | N | D | hypotheses | weights | confidence |
| --- | --- | --- | --- | --- | --- | --- | --- |
| ``auto`` (default) | the scene and device decide | ``dtu`` for DTU-like cams, ``general`` for the others; on a CPU at most :data:`CPU_LIMITS` | | | | | |
| ``fast`` | speed first: coarse input and sweep | fit in 320x256, crop to /8 | 5 | 64 | linear | DTU | 0.3 |
| ``balanced`` = ``general`` | completeness and speed | fit in 800x600, crop to /8 | 5 | 192 | inverse when max >= 3 min | DTU | 0.3 |
| ``accurate`` = ``dtu`` | accuracy first (the authors' DTU settings) | fit in 800x600, crop to /8 | 7 | 512 | linear | DTU | 0.3 |
| ``tanks`` | the authors' Tanks and Temples settings | fit in 1024x544 or 960x544 (``--tanks-size``), pad | 7 | 512 | inverse | BlendedMVS | 0.2 |
| ``blendedmvs`` | the BlendedMVS settings | fit in 768x576, crop to /8 | 7 | 128 | inverse | BlendedMVS | 0.2 |

A preset fixes the depth RANGE a sweep covers, not an interval: ``--num-depths`` changes the spacing
and the hypotheses still span the range (:mod:`aarmvs.pipeline.depth.sweep`; ``dtu`` sweeps
425-936 mm on DTU with any D, as the authors' D=512 x 0.4 does). ``--interval-scale`` or
``--depth-min/--depth-max`` override the range, and the run then warns when it covers under 95 % of
the scene's.

``auto`` calls a scene DTU-like when every cam file ends in DTU's two-number line (``depth_min
depth_interval``, no far end); imports, photos (through SfM), Tanks and BlendedMVS cams carry a far
end and get ``general``. On a CPU, ``auto`` lowers the input size, N and D that the user did not
give to :data:`CPU_LIMITS`; the filter stays the chosen preset's (its geometric test follows the
coarser sweep by itself, :mod:`aarmvs.pipeline.fusion.filtering`). The run prints its plan with a
time estimate before the depth stage.

The DTU confidence threshold is the paper's 0.3 (the authors' DTU fusion script uses 0.35: pass
``--confidence 0.35`` to reproduce it); Tanks and BlendedMVS use their Tanks script's 0.2;
the other filtering options keep the :class:`aarmvs.pipeline.fusion.options.FusionOptions` defaults. The
geometric test's factors per level follow the depth resolution of the hypotheses (and of the
refinement) in every preset: the paper's 0.25 px and 1/1300 at the ``dtu`` preset's D=512, looser in
proportion for coarser sweeps such as ``fast`` (see :mod:`aarmvs.pipeline.fusion.filtering`);
``--pixel-factor`` and ``--depth-factor`` fix them instead. Every preset refines the depth below the
hypothesis spacing (``--refine parabola``; ``--refine none`` is the authors' winner-take-all) and keeps,
besides the authors' levels 2-10, level 1 (one source within the tightest factors;
``--level-one-factor`` loosens it) and level 0 (no agreeing source, confidence >= 0.5,
``--level-zero-confidence``, texture in the image, ``--level-zero-contrast``) where no source opposes the pixel (``--levels 2 3 4 5 6 7 8 9 10`` is the authors' rule).

``dtu`` and ``tanks`` are the authors' evaluation settings (scripts/eval_dtu.sh, eval_tnt.sh); the
authors pick the Tanks size per scene (1024 wide for most intermediate scenes, 960 for the rest).
"""

from __future__ import annotations

from dataclasses import fields, replace

from aarmvs.errors import AarmvsError
from aarmvs.pipeline.depth.options import DepthOptions
from aarmvs.pipeline.fusion.options import FusionOptions

TANKS_SIZES = {"1024": (1024, 544), "960": (960, 544)}

AUTO = "auto"
PRESETS: dict[str, dict] = {
    "dtu": dict(weights="dtu", max_size=(800, 600), fit="crop", num_views=7, num_depths=512, inverse_depth=False),
    "tanks": dict(weights="blended", max_size=(1024, 544), fit="pad", num_views=7, num_depths=512, inverse_depth=True),
    "blendedmvs": dict(weights="blended", max_size=(768, 576), fit="crop", num_views=7, num_depths=128,
                       inverse_depth=True),
    "general": dict(weights="dtu", max_size=(800, 600), fit="crop", num_views=5, num_depths=192, inverse_depth=None),
    "fast": dict(weights="dtu", max_size=(320, 256), fit="crop", num_views=5, num_depths=64, inverse_depth=False),
}
#: Names by what a preset trades, for the dataset presets they stand for.
PRESET_ALIASES = {"balanced": "general", "accurate": "dtu"}
#: What each preset trades (the first column of :func:`preset_table`).
PRESET_TRADES = {
    "fast": "speed first: a coarse input and sweep",
    "general": "completeness and speed (alias balanced)",
    "dtu": "accuracy first: the authors' DTU settings (alias accurate)",
    "tanks": "the authors' Tanks and Temples settings",
    "blendedmvs": "the BlendedMVS settings",
}
PRESET_NAMES = (AUTO, "fast", "balanced", "accurate", *(name for name in PRESETS if name != "fast"))
#: What ``auto`` lowers on a CPU (each only when the user did not set it).
CPU_LIMITS = dict(max_size=(320, 240), num_views=5, num_depths=64)


def canonical_preset(name: str) -> str:
    """The preset a name stands for (``accurate`` -> ``dtu``, ``balanced`` -> ``general``)."""
    return PRESET_ALIASES.get(name, name)


PRESET_FUSION: dict[str, dict] = {
    "dtu": dict(confidence_threshold=0.3),
    "tanks": dict(confidence_threshold=0.2),
    "blendedmvs": dict(confidence_threshold=0.2),
    "general": dict(confidence_threshold=0.3),
    "fast": dict(confidence_threshold=0.3),
}


def preset_fusion_options(name: str) -> FusionOptions:
    """The fusion (filtering) options of a preset (``auto``: those of ``general`` until the scene is known)."""
    name = "general" if name == AUTO else canonical_preset(name)
    if name not in PRESET_FUSION:
        raise AarmvsError(f"unknown preset {name!r}: choose one of {', '.join(PRESET_NAMES)}")
    return FusionOptions(**PRESET_FUSION[name])


def preset_depth_options(name: str, tanks_size: str = "1024") -> DepthOptions:
    """The depth options of a preset (``auto``: those of ``general`` until the scene is known)."""
    name = "general" if name == AUTO else canonical_preset(name)
    if name not in PRESETS:
        raise AarmvsError(f"unknown preset {name!r}: choose one of {', '.join(PRESET_NAMES)}")
    values = dict(PRESETS[name])
    if name == "tanks":
        if tanks_size not in TANKS_SIZES:
            raise AarmvsError(f"--tanks-size must be one of {', '.join(TANKS_SIZES)}, got {tanks_size!r}")
        values["max_size"] = TANKS_SIZES[tanks_size]
    return DepthOptions.from_values(values)


def is_dtu_like(scene) -> bool:
    """Every cam file ends in DTU's two-number line (depth_min, depth_interval: no far end)."""
    return all(view.depth_max is None and not view.num_depth for view in scene.views.values())


def auto_preset(scene) -> str:
    """The preset ``auto`` stands for on this scene."""
    return "dtu" if is_dtu_like(scene) else "general"


def cpu_sized(options: DepthOptions, given: set[str]) -> DepthOptions:
    """``options`` with the input size, N and D lowered to :data:`CPU_LIMITS` where not in ``given``."""
    limits = CPU_LIMITS
    changes = {}
    if "max_size" not in given:
        changes["max_size"] = tuple(min(a, b) for a, b in zip(options.prepare.max_size, limits["max_size"]))
    for name in ("num_views", "num_depths"):
        if name not in given:
            changes[name] = min(getattr(options, name), limits[name])
    return options.replaced(**changes)


def resolve_auto(scene, device, given_depth: dict, given_fusion: dict):
    """``(preset name, DepthOptions, FusionOptions)`` that ``auto`` stands for on ``scene`` and ``device``.

    ``given_*``: the settings the user gave (None values count as not given), applied last.
    """
    return resolve_preset(auto_preset(scene), device, given_depth, given_fusion)


def resolve_preset(name: str, device, given_depth: dict, given_fusion: dict):
    """``(name, DepthOptions, FusionOptions)`` that ``auto`` gives a scene of preset ``name`` on ``device``
    (for a folder of photos before SfM: its scene is never DTU-like, so ``general``)."""
    depth, fusion = preset_depth_options(name), preset_fusion_options(name)
    if device.type == "cpu":
        # A smaller sweep needs no other fusion settings: the geometric test follows its depth resolution.
        depth = cpu_sized(depth, {key for key, value in given_depth.items() if value is not None})
    return name, with_overrides(depth, given_depth), with_overrides(fusion, given_fusion)


def with_overrides(options, overrides: dict):
    """``options`` (a dataclass) with every non-None value of ``overrides`` that names a field replaced
    (for :class:`DepthOptions`, one of its :meth:`~DepthOptions.value_names`)."""
    names = set(options.value_names()) if isinstance(options, DepthOptions) else {field.name for field in fields(options)}
    unknown = set(overrides) - names
    if unknown:
        raise AarmvsError(f"unknown {type(options).__name__} setting(s): {', '.join(sorted(unknown))}")
    changes = {key: value for key, value in overrides.items() if value is not None}
    return options.replaced(**changes) if isinstance(options, DepthOptions) else replace(options, **changes)



def preset_table() -> str:
    """The presets as ``--help`` shows them, from their settings: what each trades and what it sets."""
    def sweep(values: dict) -> str:
        inverse = {True: "inverse", False: "linear", None: "inverse when far >= 3x near"}[values["inverse_depth"]]
        return f"N={values['num_views']}, D={values['num_depths']} ({inverse})"

    limits = CPU_LIMITS
    lines = ["presets (--preset; every value can be overridden by its flag):",
             f"  auto        the scene decides: dtu for DTU-like cams (no far end), general for the others; on a "
             f"CPU the input, N and D not given are capped at {limits['max_size'][0]}x{limits['max_size'][1]}, "
             f"N={limits['num_views']}, D={limits['num_depths']}"]
    for name in ("fast", "general", "dtu", "tanks", "blendedmvs"):
        values = PRESETS[name]
        size = " or ".join(f"{w}x{h}" for w, h in TANKS_SIZES.values()) if name == "tanks" else \
            f"{values['max_size'][0]}x{values['max_size'][1]}"
        lines.append(f"  {name:<11} {PRESET_TRADES[name]}: input within {size}, {sweep(values)}, "
                     f"{values['weights']} weights, confidence >= {PRESET_FUSION[name]['confidence_threshold']:g}")
    import textwrap

    return "\n".join(textwrap.fill(line, 100, subsequent_indent=" " * 14) for line in lines)
