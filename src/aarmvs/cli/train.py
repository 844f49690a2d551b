"""``aarmvs train [CONFIG] [--option value ...]``: train or fine-tune the network.

Every field of aarmvs.training.options.TrainConfig is a flag (``num_depths`` -> ``--num-depths``);
a JSON/TOML config file sets options first and flags override it. ``--resume latest --out-dir RUN``
without a config file continues RUN with the options it was started with (RUN/config.json).
Multi-GPU / multi-node: ``torchrun --nproc-per-node N $(which aarmvs) train ...``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from aarmvs.cli._common import add_command, parse_size, show_size
from aarmvs.cli._options import Flag, add_option_flags, given_options
from aarmvs.training.options import DEPRECATED_NAMES, DEPRECATED_SIZE_NAMES, TrainConfig, load_config

#: The deprecated flags (earlier releases' names) and how each parses its value.
DEPRECATED_FLAGS = {"views": int, "num_depth": int, "precision": str, "width": int, "height": int}


def register(subparsers) -> None:
    """Adds ``aarmvs train``."""
    parser = add_command(subparsers, "train", "train or fine-tune AA-RMVSNet (DTU, BlendedMVS, synthetic data)",
                         description=__doc__)
    parser.add_argument("config", nargs="?", default=None, help="JSON or TOML file of options (flags override it)")
    add_option_flags(parser, TrainConfig, base=TrainConfig(), set_defaults=False,
                     flags={"max_size": Flag(parse=parse_size, metavar="WxH", show=show_size)})
    deprecated = parser.add_argument_group("deprecated names (read with a note; they go in the next release)")
    for name, parse in DEPRECATED_FLAGS.items():
        today = DEPRECATED_NAMES.get(name, "max_size")
        alias = deprecated.add_argument("--" + name.replace("_", "-"), dest=f"deprecated.{name}", type=parse,
                                default=argparse.SUPPRESS, metavar="INT" if parse is int else "TEXT",
                                help=f"deprecated: use --{today.replace('_', '-')}" + (f" ({name})" if name in DEPRECATED_SIZE_NAMES else ""))
        alias.option_field = f"TrainConfig.{today}"
    parser.set_defaults(func=run)


def config_overrides(args: argparse.Namespace) -> dict:
    """The config values given as flags (a list given as ``all`` or ``none`` becomes None); deprecated
    flags under their old names, which :meth:`TrainConfig.updated` renames with a note."""
    old = {name: getattr(args, f"deprecated.{name}") for name in DEPRECATED_FLAGS if hasattr(args, f"deprecated.{name}")}
    return {**old, **given_options(args, TrainConfig)}


def run(args: argparse.Namespace) -> int:
    from aarmvs.training.trainer import train

    overrides = config_overrides(args)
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
