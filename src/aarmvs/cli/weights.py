"""``aarmvs weights download|convert|info|params``: get, convert and inspect network weights."""

from __future__ import annotations

import argparse

from aarmvs.cli._common import HelpFormatter, add_command


def register(subparsers) -> None:
    parser = add_command(subparsers, "weights", "download, convert and inspect AA-RMVSNet weights")
    actions = parser.add_subparsers(dest="action", metavar="ACTION", required=True)

    download = actions.add_parser(
        "download", help="fetch the authors' released weights into the cache (sha256-checked)", formatter_class=HelpFormatter
    )
    download.add_argument("name", choices=["dtu", "blended"], help="which released checkpoint")
    download.add_argument(
        "--base-url", default=None,
        help="folder URL to fetch from (default: $AARMVS_WEIGHTS_URL or the authors' GitHub checkpoints folder)",
    )
    download.add_argument("--dest", default=None, help="folder to save into (default: the user cache, see `weights info`)")
    download.add_argument("--force", action="store_true", help="download even if a verified copy exists")
    download.set_defaults(func=run_download)

    convert = actions.add_parser(
        "convert", help="convert a legacy .ckpt to .safetensors plus a JSON config", formatter_class=HelpFormatter
    )
    convert.add_argument("checkpoint", help="legacy checkpoint (.ckpt/.pth with a 'model' state dict)")
    convert.add_argument("output", help="output .safetensors path (a .json sidecar is written beside it)")
    _add_config_options(convert)
    convert.set_defaults(func=run_convert)

    info = actions.add_parser("info", help="print parameter counts per part of stored weights", formatter_class=HelpFormatter)
    info.add_argument("weights", help="'dtu', 'blended', a .ckpt or a .safetensors path")
    info.set_defaults(func=run_info)

    params = actions.add_parser(
        "params", help="print parameter counts of a freshly built network", formatter_class=HelpFormatter
    )
    _add_config_options(params)
    params.set_defaults(func=run_params)


def _add_config_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--layout", choices=["v2", "paper"], default="v2", help="network layout")
    parser.add_argument("--no-intra-view-aa", action="store_true", help="plain convs instead of deformable ones")
    parser.add_argument("--no-inter-view-aa", action="store_true", help="plain mean of the per-view costs")


def _config(args: argparse.Namespace):
    from aarmvs.model.network_config import NetworkConfig

    return NetworkConfig(args.layout, not args.no_intra_view_aa, not args.no_inter_view_aa).validate()


def _print_counts(model) -> None:
    from aarmvs.model.weights import parameter_counts

    print(f"config: {model.config.to_json()}")
    for part, count in parameter_counts(model).items():
        print(f"{part:>20}: {count:,}")


def run_download(args: argparse.Namespace) -> int:
    from aarmvs.model.weights import download_weights

    path = download_weights(args.name, base_url=args.base_url, destination=args.dest, force=args.force)
    print(f"{args.name} weights verified at {path}")
    return 0


def run_convert(args: argparse.Namespace) -> int:
    from aarmvs.model.weights import convert_checkpoint

    output = convert_checkpoint(args.checkpoint, args.output, _config(args))
    print(f"wrote {output} and {output.with_suffix('.json')}")
    return 0


def run_info(args: argparse.Namespace) -> int:
    from aarmvs.model.weight_files import weights_file

    path = weights_file(args.weights)  # a wrong path is refused before torch loads
    from aarmvs.model.weights import cache_dir, load_network, sha256_file

    model = load_network(path)
    print(f"weights: {path} (sha256 {sha256_file(path)})")
    print(f"cache folder: {cache_dir()}")
    _print_counts(model)
    return 0


def run_params(args: argparse.Namespace) -> int:
    from aarmvs.model.network import AARMVSNet

    _print_counts(AARMVSNet(_config(args)))
    return 0
