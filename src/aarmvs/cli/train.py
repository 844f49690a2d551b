"""``aarmvs train [CONFIG] [--option value ...]``: train or fine-tune the network.

Every field of :class:`aarmvs.training.config.TrainConfig` is a flag (``num_depth`` -> ``--num-depth``);
a JSON/TOML config file sets options first and flags override it. ``--resume latest --out-dir RUN``
without a config file continues RUN with the options it was started with (RUN/config.json).
Multi-GPU / multi-node: ``torchrun --nproc-per-node N $(which aarmvs) train ...``.
"""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing
from pathlib import Path

from aarmvs.cli._common import add_command

NONE_WORDS = ("none", "null")


def _optional(parse):
    """A parser that reads ``none``/``null`` (and ``all`` for lists) as None."""

    def parse_optional(text: str):
        return None if text.lower() in NONE_WORDS else parse(text)

    return parse_optional


def _unwrap_optional(annotation) -> tuple[object, bool]:
    """``(inner type, may be None)`` of ``X | None`` annotations."""
    if isinstance(annotation, types.UnionType) or typing.get_origin(annotation) is typing.Union:
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        return args[0], True
    return annotation, False


def _add_field_option(parser: argparse.ArgumentParser, field: dataclasses.Field, annotation, help_text: str) -> None:
    """One ``--flag`` for a config field; its default stays unset so only given flags override."""
    flag = "--" + field.name.replace("_", "-")
    default = field.default if field.default is not dataclasses.MISSING else field.default_factory()
    help_text = f"{help_text} (default: {default})"
    inner, optional = _unwrap_optional(annotation)
    common = {"dest": field.name, "default": argparse.SUPPRESS, "help": help_text}
    if inner is bool:
        parser.add_argument(flag, action=argparse.BooleanOptionalAction, **common)
    elif typing.get_origin(inner) is list:
        item = typing.get_args(inner)[0]
        if optional:  # e.g. --lightings all
            parser.add_argument(flag, nargs="+", metavar="VALUE|all",
                                type=lambda t, item=item: None if t.lower() in ("all",) + NONE_WORDS else item(t),
                                **common)
        else:
            parser.add_argument(flag, nargs="+", type=item, metavar="VALUE", **common)
    else:
        parse = _optional(inner) if optional else inner
        parser.add_argument(flag, type=parse, metavar=inner.__name__.upper(), **common)


def register(subparsers) -> None:
    """Adds ``aarmvs train``."""
    from aarmvs.training.config import TrainConfig, option_help

    parser = add_command(subparsers, "train", "train or fine-tune AA-RMVSNet (DTU, BlendedMVS, synthetic data)",
                         description=__doc__)
    parser.add_argument("config", nargs="?", default=None, help="JSON or TOML file of options (flags override it)")
    helps = option_help()
    hints = typing.get_type_hints(TrainConfig)
    for field in dataclasses.fields(TrainConfig):
        _add_field_option(parser, field, hints[field.name], helps.get(field.name, field.name))
    parser.set_defaults(func=run)


def _overrides(args: argparse.Namespace) -> dict:
    """The config values given as flags (lists of one ``all``/``none`` become None)."""
    from aarmvs.training.config import TrainConfig

    names = {f.name for f in dataclasses.fields(TrainConfig)}
    values = {}
    for name in names & set(vars(args)):
        value = getattr(args, name)
        if isinstance(value, list) and any(v is None for v in value):
            value = None
        values[name] = value
    return values


def run(args: argparse.Namespace) -> int:
    from aarmvs.training.config import load_config
    from aarmvs.training.trainer import train

    overrides = _overrides(args)
    config_path = args.config
    if config_path is None and overrides.get("resume"):
        stored = Path(overrides.get("out_dir", "runs/train")) / "config.json"
        config_path = stored if stored.is_file() else None
    config = load_config(config_path, overrides)
    result = train(config)
    if result.history and "val_mae" in result.history[-1]:
        last = result.history[-1]
        shares = ", ".join(f"{k[11:]}: {100 * v:.1f}%" for k, v in last.items() if k.startswith("val_within_"))
        print(f"epoch {last['epoch']}: validation mean absolute error {last['val_mae']:.3f} ({shares})")
    print(f"trained {result.global_step} steps; checkpoint: {result.last_checkpoint}"
          + (f"; best: {result.best_checkpoint}" if result.best_checkpoint else ""))
    return 0
