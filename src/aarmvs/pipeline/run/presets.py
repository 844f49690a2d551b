"""Named settings for ``aarmvs reconstruct --preset``; every value can be overridden by a flag.

| preset | input | N | D | hypotheses | weights | confidence |
| --- | --- | --- | --- | --- | --- | --- |
| ``dtu`` | fit in 800x600, centre-crop to /8 | 7 | 512 | linear, interval x 0.4 | DTU | 0.3 |
| ``tanks`` | fit in 1024x544 or 960x544 (``--tanks-size``), pad | 7 | 512 | inverse, cam min..max | BlendedMVS | 0.2 |
| ``blendedmvs`` | fit in 768x576, crop to /8 | 7 | 128 | inverse, cam min..max | BlendedMVS | 0.2 |
| ``fast`` (ours) | fit in 320x256, crop to /8 | 5 | 64 | linear, interval x 3.0 | DTU | 0.3 |

The DTU confidence threshold is the paper's 0.3 (the authors' DTU fusion script uses 0.35: pass
``--confidence 0.35`` to reproduce it); Tanks and BlendedMVS use their Tanks script's 0.2;
the other filtering options keep the :class:`aarmvs.pipeline.fusion.options.FusionOptions` defaults, except
in ``fast``: with 64 hypotheses a winner-take-all depth is quantised to ~1% of the depth, far coarser
than the geometric test's 1/1300 per level, so ``fast`` allows 1/250 and 0.5 px per level (on a
synthetic scene this lifts recall at 1% of the median depth from 74% to 83% at 99% precision).

``dtu`` and ``tanks`` are the authors' evaluation settings (scripts/eval_dtu.sh, eval_tnt.sh); the
authors pick the Tanks size per scene (1024 wide for most intermediate scenes, 960 for the rest).
"""

from __future__ import annotations

from dataclasses import fields, replace

from aarmvs.errors import AarmvsError
from aarmvs.pipeline.depth.options import DepthOptions
from aarmvs.pipeline.fusion.options import FusionOptions

TANKS_SIZES = {"1024": (1024, 544), "960": (960, 544)}

PRESETS: dict[str, dict] = {
    "dtu": dict(weights="dtu", max_size=(800, 600), fit="crop", num_views=7, num_depths=512,
                interval_scale=0.4, inverse_depth=False),
    "tanks": dict(weights="blended", max_size=(1024, 544), fit="pad", num_views=7, num_depths=512,
                  interval_scale=1.0, inverse_depth=True),
    "blendedmvs": dict(weights="blended", max_size=(768, 576), fit="crop", num_views=7, num_depths=128,
                       interval_scale=1.0, inverse_depth=True),
    "fast": dict(weights="dtu", max_size=(320, 256), fit="crop", num_views=5, num_depths=64,
                 interval_scale=3.0, inverse_depth=False),
}


PRESET_FUSION: dict[str, dict] = {
    "dtu": dict(confidence_threshold=0.3),
    "tanks": dict(confidence_threshold=0.2),
    "blendedmvs": dict(confidence_threshold=0.2),
    "fast": dict(confidence_threshold=0.3, depth_factor=1.0 / 250.0, pixel_factor=0.5),
}


def preset_fusion_options(name: str) -> FusionOptions:
    """The fusion (filtering) options of a preset."""
    if name not in PRESET_FUSION:
        raise AarmvsError(f"unknown preset {name!r}: choose one of {', '.join(PRESETS)}")
    return FusionOptions(**PRESET_FUSION[name])


def preset_depth_options(name: str, tanks_size: str = "1024") -> DepthOptions:
    """The depth options of a preset."""
    if name not in PRESETS:
        raise AarmvsError(f"unknown preset {name!r}: choose one of {', '.join(PRESETS)}")
    values = dict(PRESETS[name])
    if name == "tanks":
        if tanks_size not in TANKS_SIZES:
            raise AarmvsError(f"--tanks-size must be one of {', '.join(TANKS_SIZES)}, got {tanks_size!r}")
        values["max_size"] = TANKS_SIZES[tanks_size]
    return DepthOptions(**values)


def with_overrides(options, overrides: dict):
    """``options`` (a dataclass) with every non-None value of ``overrides`` that names a field replaced."""
    names = {field.name for field in fields(options)}
    unknown = set(overrides) - names
    if unknown:
        raise AarmvsError(f"unknown {type(options).__name__} setting(s): {', '.join(sorted(unknown))}")
    return replace(options, **{key: value for key, value in overrides.items() if value is not None})
