"""Network weights: the authors' released checkpoints, safetensors conversion, download and lookup.

The released checkpoints are legacy pickles ``{'epoch', 'model', 'optimizer'}``; they are read with
``torch.load(weights_only=True)`` (no arbitrary code runs) and their ``module.`` prefixes (DataParallel)
are stripped. aarmvs' own format is a ``.safetensors`` file whose metadata holds the network config,
plus a JSON sidecar (same name, ``.json``) with that config for people and tools.

``load_network("dtu")`` / ``load_network("blended")`` look for the released weights in the user cache
(``$AARMVS_CACHE/weights`` if set, else ``~/.cache/aarmvs/weights``), then in ``../shared/weights``
beside the repository and beside the current directory (:mod:`aarmvs.model.weight_files`, which loads
no torch). ``aarmvs weights download dtu`` fills the cache.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import urllib.error
import urllib.request
import warnings
from pathlib import Path

import torch

from aarmvs.errors import AarmvsError, file_error
from aarmvs.io.manifest import check_output_file
from aarmvs.io.atomic import atomic_path
from aarmvs.io.decode import not_an_object, read_document
from aarmvs.model.network_config import NetworkConfig
from aarmvs.model.network import AARMVSNet
from aarmvs.model import weight_files
from aarmvs.model.weight_files import (BASE_URL_ENV, CACHE_ENV, DEFAULT_BASE_URL, RELEASED, ReleasedWeights,  # noqa: F401
    cache_dir, missing_weights_message, search_dirs, sha256_file)

CONFIG_METADATA_KEY = "aarmvs_network_config"


def find_released(name: str) -> Path:
    """:func:`aarmvs.model.weight_files.find_released` in this module's :func:`search_dirs`."""
    return weight_files.find_released(name, search_dirs())


def weights_file(spec: str | Path) -> Path:
    """:func:`aarmvs.model.weight_files.weights_file` in this module's :func:`search_dirs`."""
    return weight_files.weights_file(spec, search_dirs())


# Reading and writing -------------------------------------------------------------------------------
def strip_module_prefix(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """Removes the ``module.`` prefix that ``DataParallel`` adds to every key."""
    return {key.removeprefix("module."): value for key, value in state.items()}


#: A pickle (protocol 2 and later) and a zip archive (torch's own format) begin with these bytes.
_CHECKPOINT_MAGIC = (b"\x80", b"PK\x03\x04")


def unpickling_reason(error: Exception, path: Path | None = None) -> str:
    """Our own phrase for a ``torch.load`` failure; torch's text is never passed on, as its advice (turn
    the weights-only mode off) is exactly what must never be done with an untrusted file."""
    text = str(error)
    if path is not None:
        try:
            with open(path, "rb") as handle:
                head = handle.read(4)
        except OSError:
            head = b""
        if not head.startswith(_CHECKPOINT_MAGIC):
            return "neither a zip archive nor a pickle"
    named = re.search(r"(?:Unsupported global: GLOBAL|unsupported GLOBAL) ([\w.]+)", text)
    if named:
        return (f"it calls the Python object {named.group(1)}, which a checkpoint of tensors never needs; "
                "only tensors and plain values are loaded, so nothing was run")
    if "zip archive" in text or "central directory" in text:
        return "a damaged zip archive (truncated or modified)"
    if isinstance(error, (EOFError,)) or "ran out of input" in text.lower():
        return "the file ends early (truncated)"
    return f"a malformed pickle ({type(error).__name__})"


def read_checkpoint(path: str | Path) -> dict[str, torch.Tensor]:
    """The state dict of a legacy ``.ckpt``/``.pth`` (``{'model': ...}`` or a bare state dict), on the CPU."""
    path = Path(path)
    if not path.is_file():
        raise file_error(path, "no such checkpoint file")
    try:
        with warnings.catch_warnings():  # torch warns about pickle protocols; the file's verdict is enough
            warnings.simplefilter("ignore")
            content = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as error:  # noqa: BLE001 - any unpickling failure is a bad file for the user
        raise file_error(path, f"not a readable PyTorch checkpoint ({unpickling_reason(error, path)})") from None
    state = content.get("model", content.get("state_dict", content)) if isinstance(content, dict) else None
    if not isinstance(state, dict) or not all(isinstance(value, torch.Tensor) for value in state.values()):
        raise file_error(path, "checkpoint holds no state dict of tensors (expected a 'model' entry)")
    return strip_module_prefix(state)


def read_safetensors(path: str | Path) -> tuple[dict[str, torch.Tensor], NetworkConfig]:
    """Tensors and network config of an aarmvs ``.safetensors`` file (config from metadata or sidecar)."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file, safe_open

    path = Path(path)
    if not path.is_file():
        raise file_error(path, "no such weights file")
    try:
        with safe_open(str(path), framework="pt") as handle:
            metadata = handle.metadata() or {}
        state = load_file(str(path), device="cpu")
    except (SafetensorError, OSError, ValueError) as error:
        raise file_error(path, f"not a readable safetensors file ({error})") from None
    text = metadata.get(CONFIG_METADATA_KEY)
    sidecar = path.with_suffix(".json")
    if text is not None:
        return strip_module_prefix(state), NetworkConfig.from_json(text, f"{path} (metadata {CONFIG_METADATA_KEY})")
    if sidecar.is_file():
        document = read_document(sidecar, "weights sidecar")
        if not isinstance(document, dict):
            raise not_an_object(sidecar, "the weights sidecar", document)
        config = document.get("config", {})
        return strip_module_prefix(state), NetworkConfig.from_json(json.dumps(config), str(sidecar))
    return strip_module_prefix(state), NetworkConfig()


def save_safetensors(tensors: dict[str, torch.Tensor], temporary: Path, path: Path,
                     metadata: dict[str, str] | None = None) -> None:
    """safetensors' ``save_file`` into ``temporary``; its I/O errors (a full disk) name ``path``, where the
    file was to end up."""
    from safetensors import SafetensorError
    from safetensors.torch import save_file

    try:
        save_file(tensors, str(temporary), metadata=metadata)
    except SafetensorError as error:
        reason = str(error).split("I/O error: ")[-1].split(" (os error")[0]
        raise file_error(path, f"cannot write ({reason})") from None


def save_network(model: AARMVSNet, path: str | Path, extra: dict | None = None) -> Path:
    """Writes ``model`` as safetensors (config in the metadata) plus a JSON sidecar, both atomically."""
    path = Path(path)
    state = {key: value.detach().cpu().contiguous() for key, value in model.state_dict().items()}
    config_text = model.config.to_json()
    with atomic_path(path) as temporary:
        save_safetensors(state, temporary, path, metadata={CONFIG_METADATA_KEY: config_text})
    sidecar = {"config": json.loads(config_text), "parameters": parameter_counts(model), **(extra or {})}
    with atomic_path(path.with_suffix(".json")) as temporary:
        temporary.write_text(json.dumps(sidecar, indent=2, sort_keys=True) + "\n")
    return path


def describe_key_mismatch(expected: list[str], given: list[str], shown: int = 3) -> str:
    """Which keys are missing and which unexpected (the first ``shown`` of each), in one phrase."""
    missing = [key for key in expected if key not in set(given)]
    unexpected = [key for key in given if key not in set(expected)]
    parts = []
    for label, keys in (("missing", missing), ("unexpected", unexpected)):
        if keys:
            more = f" and {len(keys) - shown} more" if len(keys) > shown else ""
            parts.append(f"{len(keys)} {label} ({', '.join(keys[:shown])}{more})")
    return "; ".join(parts)


def load_state_strictly(model: torch.nn.Module, state: dict[str, torch.Tensor], source: str | Path) -> None:
    """Loads ``state`` into ``model`` strictly; a mismatch names ``source``, the keys and the expected layout."""
    expected = model.state_dict()
    config = getattr(model, "config", None)
    layout = f"the {config.layout} network" if config is not None else "the network"
    keys = describe_key_mismatch(list(expected), list(state))
    if keys:
        raise file_error(source, f"weights do not fit {layout}: keys {keys}")
    shapes = [f"{key} {tuple(value.shape)} (expected {tuple(expected[key].shape)})"
              for key, value in state.items() if tuple(value.shape) != tuple(expected[key].shape)]
    if shapes:
        more = f" and {len(shapes) - 3} more" if len(shapes) > 3 else ""
        raise file_error(source, f"weights do not fit {layout}: shapes differ: {', '.join(shapes[:3])}{more}")
    not_finite = [key for key, value in state.items() if value.is_floating_point() and not torch.isfinite(value).all()]
    if not_finite:
        more = f" and {len(not_finite) - 3} more" if len(not_finite) > 3 else ""
        raise file_error(source, f"weights hold NaN or infinite values in {', '.join(not_finite[:3])}{more} "
                         "(a diverged training run?); use an earlier checkpoint")
    model.load_state_dict(state, strict=True)


def build_loaded(state: dict[str, torch.Tensor], config: NetworkConfig, source: str | Path) -> AARMVSNet:
    """An :class:`AARMVSNet` with ``state`` loaded strictly; a mismatch names ``source``."""
    model = AARMVSNet(config)
    load_state_strictly(model, state, source)
    return model


def load_network(spec: str | Path, device: str | torch.device = "cpu", config: NetworkConfig | None = None) -> AARMVSNet:
    """The network for ``spec``: ``"dtu"``, ``"blended"``, a ``.ckpt``/``.pth`` or a ``.safetensors`` path,
    or a training checkpoint folder holding ``model.safetensors``.

    Legacy checkpoints use ``config`` (default: the released v2 layout). Returned in eval mode.
    """
    path = weights_file(spec)
    if path.suffix == ".safetensors":
        state, stored_config = read_safetensors(path)
        model = build_loaded(state, config or stored_config, path)
    else:
        model = build_loaded(read_checkpoint(path), config or NetworkConfig(), path)
    return model.to(device).eval()


def convert_checkpoint(checkpoint: str | Path, output: str | Path, config: NetworkConfig | None = None) -> Path:
    """Converts a legacy checkpoint to safetensors + JSON (checked by loading it into the network first).

    The output's format follows its suffix: only ``.safetensors`` is written; neither it nor its JSON
    sidecar may be the checkpoint itself."""
    output = Path(output)
    check_output_file(output, inputs=[checkpoint])
    if output.suffix != ".safetensors":
        raise file_error(output, f"the converted weights are safetensors: name the output *.safetensors, not "
                         f"*{output.suffix or ' (no suffix)'}")
    check_output_file(output.with_suffix(".json"), inputs=[checkpoint])
    model = build_loaded(read_checkpoint(checkpoint), config or NetworkConfig(), checkpoint)
    return save_network(model, output, extra={"source": Path(checkpoint).name, "source_sha256": sha256_file(checkpoint)})


# Download --------------------------------------------------------------------------------------------
def download_weights(name: str, base_url: str | None = None, destination: str | Path | None = None, force: bool = False) -> Path:
    """Fetches released weights ``name`` into the cache (or ``destination`` folder), checking sha256.

    ``base_url`` (default ``$AARMVS_WEIGHTS_URL`` or the authors' GitHub) may be any urllib URL, e.g.
    ``file:///path/to/folder/``. An existing file with the right checksum is kept unless ``force``.
    """
    if name not in RELEASED:
        raise AarmvsError(f"unknown released weights {name!r}; choose one of {', '.join(RELEASED)}")
    release = RELEASED[name]
    folder = Path(destination) if destination is not None else cache_dir()
    target = folder / release.filename
    if target.is_file() and not force and sha256_file(target) == release.sha256:
        return target
    base = base_url or os.environ.get(BASE_URL_ENV) or DEFAULT_BASE_URL
    url = base.rstrip("/") + "/" + release.filename
    digest = hashlib.sha256()
    with atomic_path(target) as temporary:
        try:
            with urllib.request.urlopen(url, timeout=60) as response, open(temporary, "wb") as handle:
                for chunk in iter(lambda: response.read(1 << 20), b""):
                    digest.update(chunk)
                    handle.write(chunk)
        except (urllib.error.URLError, OSError, ValueError) as error:
            raise AarmvsError(f"{url}: download failed ({error}); check the network or pass --base-url") from None
        if digest.hexdigest() != release.sha256:
            raise AarmvsError(
                f"{url}: sha256 {digest.hexdigest()} does not match the expected {release.sha256}; nothing was saved"
            )
    return target


# Introspection ---------------------------------------------------------------------------------------
def parameter_counts(model: AARMVSNet) -> dict[str, int]:
    """Parameters per top-level part (``feature``, ``omega``, ``cost_regularization``) and ``total``."""
    counts = {name: sum(p.numel() for p in child.parameters()) for name, child in model.named_children()}
    counts["total"] = sum(counts.values())
    return counts


def resolve_weights(spec: str) -> str:
    """A local path of the weights: a given path, the released file found locally, or downloaded."""
    if spec not in RELEASED:
        return spec
    try:
        return str(find_released(spec))
    except AarmvsError:
        print(f"released weights '{spec}' not found locally; downloading them")
        return str(download_weights(spec))
