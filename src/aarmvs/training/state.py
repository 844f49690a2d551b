"""The training state of a checkpoint, stored so that loading it runs no code.

A checkpoint folder holds ``state.json`` (plain values) and ``state.safetensors`` (the tensors: optimiser
moments, RNG states). Nested values are encoded in JSON with three markers, and nothing else is
accepted when reading:

* ``{"$tensor": "t3"}``: tensor ``t3`` of the safetensors file (``"dtype": "uint32"`` marks a numpy
  array stored as int64, as numpy's RNG key);
* ``{"$tuple": [...]}``: a tuple (Python's and numpy's RNG states are tuples);
* ``{"$items": [[key, value], ...]}``: a dict whose keys are not all strings (the optimiser's
  per-parameter state is keyed by integers).

Pickled states (``state.pt``) are refused: unpickling a crafted file can run any code.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import torch
from pydantic import Field
from typing_extensions import NotRequired, TypedDict  # pydantic needs these before Python 3.12

from aarmvs.errors import file_error
from aarmvs.io.atomic import atomic_path
from aarmvs.io.decode import decode, not_an_object, read_document

STATE_JSON = "state.json"
STATE_TENSORS = "state.safetensors"
PICKLED_STATE = "state.pt"
MARKERS = ("$tensor", "$tuple", "$items")
#: The numpy arrays a state holds (numpy's RNG key is uint32); any other dtype name is refused.
ARRAY_DTYPES = ("uint32", "int32", "int64", "uint64", "float32", "float64")


class _Encoder:
    """Splits a nested value into JSON-ready data and a flat dict of tensors."""

    def __init__(self) -> None:
        self.tensors: dict[str, torch.Tensor] = {}

    def _store(self, tensor: torch.Tensor) -> str:
        key = f"t{len(self.tensors)}"
        self.tensors[key] = tensor.detach().cpu().contiguous().clone()
        return key

    def encode(self, value: Any) -> Any:
        if isinstance(value, torch.Tensor):
            return {"$tensor": self._store(value)}
        if isinstance(value, np.ndarray):
            return {"$tensor": self._store(torch.from_numpy(value.astype(np.int64))), "dtype": str(value.dtype)}
        if isinstance(value, tuple):
            return {"$tuple": [self.encode(item) for item in value]}
        if isinstance(value, list):
            return [self.encode(item) for item in value]
        if isinstance(value, dict):
            if all(isinstance(key, str) and not key.startswith("$") for key in value):
                return {key: self.encode(item) for key, item in value.items()}
            return {"$items": [[self.encode(key), self.encode(item)] for key, item in value.items()]}
        if value is None or isinstance(value, (bool, int, float, str)):
            return value
        if isinstance(value, (np.integer, np.floating, np.bool_)):
            return value.item()
        raise TypeError(f"training state: cannot store a {type(value).__name__}")


def _decode(value: Any, tensors: dict[str, torch.Tensor], path: Path) -> Any:
    """The inverse of :meth:`_Encoder.encode`; anything unexpected is a bad file."""
    if isinstance(value, list):
        return [_decode(item, tensors, path) for item in value]
    if not isinstance(value, dict):
        return value
    markers = [key for key in value if key.startswith("$")]
    if not markers:
        return {key: _decode(item, tensors, path) for key, item in value.items()}
    if len(markers) != 1 or markers[0] not in MARKERS:
        raise file_error(path, f"unknown entry {sorted(value)} (expected one of {', '.join(MARKERS)})")
    marker = markers[0]
    if marker == "$tensor":
        key = value["$tensor"]
        if not isinstance(key, str) or key not in tensors:
            raise file_error(path, f"names tensor {key!r}, which {STATE_TENSORS} does not hold")
        if "dtype" in value:
            if value["dtype"] not in ARRAY_DTYPES:
                raise file_error(path, f"unknown array dtype {value['dtype']!r} (expected one of {', '.join(ARRAY_DTYPES)})")
            return tensors[key].numpy().astype(np.dtype(value["dtype"]))
        return tensors[key]
    if marker == "$tuple":
        if not isinstance(value["$tuple"], list):
            raise file_error(path, f"a '$tuple' entry must be a list, got {type(value['$tuple']).__name__}")
        return tuple(_decode(item, tensors, path) for item in value["$tuple"])
    pairs = value["$items"]
    if not isinstance(pairs, list) or not all(isinstance(pair, list) and len(pair) == 2 for pair in pairs):
        raise file_error(path, "a '$items' entry must be a list of [key, value] pairs")
    return {_decode(key, tensors, path): _decode(item, tensors, path) for key, item in pairs}


def write_state(folder: Path, state: dict[str, Any]) -> None:
    """Writes ``state`` as ``state.json`` + ``state.safetensors`` in ``folder`` (each atomically)."""
    from aarmvs.model.weights import save_safetensors

    encoder = _Encoder()
    data = encoder.encode(state)
    with atomic_path(folder / STATE_TENSORS) as temporary:
        save_safetensors(encoder.tensors, temporary, folder / STATE_TENSORS)
    with atomic_path(folder / STATE_JSON) as temporary:
        temporary.write_text(json.dumps(data, indent=1) + "\n")


def has_state(folder: Path) -> bool:
    """True when ``folder`` holds a training state (in this format)."""
    return (folder / STATE_JSON).is_file() and (folder / STATE_TENSORS).is_file()


def read_state(folder: Path, record: Any = None) -> dict[str, Any]:
    """The state written by :func:`write_state`; a pickled or malformed state is refused with one line.
    ``record`` (a TypedDict of the JSON as stored, markers included) checks every field's type first."""
    from safetensors import SafetensorError
    from safetensors.torch import load_file

    folder = Path(folder)
    if not has_state(folder):
        if (folder / PICKLED_STATE).is_file():
            raise file_error(folder / PICKLED_STATE, "a pickled training state is never loaded (unpickling a crafted "
                             f"file can run code); resume needs {STATE_JSON} and {STATE_TENSORS} (--init {folder} "
                             "still starts from the checkpoint's model.safetensors)")
        raise file_error(folder, f"not a training checkpoint (no {STATE_JSON} and {STATE_TENSORS})")
    json_path, tensor_path = folder / STATE_JSON, folder / STATE_TENSORS
    data = read_document(json_path, "training state", finite=False)
    if not isinstance(data, dict):
        raise not_an_object(json_path, "the training state", data)
    if record is not None:
        decode(data, record, json_path)
    try:
        tensors = load_file(str(tensor_path), device="cpu")
    except (SafetensorError, OSError, ValueError) as error:
        raise file_error(tensor_path, f"not a readable safetensors file ({error})") from None
    state = _decode(data, tensors, json_path)
    if not isinstance(state, dict):
        raise file_error(json_path, "the training state must be a JSON object")
    return state


def require(state: dict[str, Any], keys: tuple[str, ...], path: Path) -> None:
    """Raises :class:`~aarmvs.errors.AarmvsError` naming ``path`` when ``state`` lacks one of ``keys``."""
    missing = [key for key in keys if key not in state]
    if missing:
        raise file_error(path, f"training state lacks {', '.join(missing)}")


# The stored form of the trainer's state, checked field by field before anything is decoded ---------------
Count = Annotated[int, Field(ge=0)]
TensorEntry = TypedDict("TensorEntry", {"$tensor": str, "dtype": NotRequired[Literal[ARRAY_DTYPES]]})
TupleEntry = TypedDict("TupleEntry", {"$tuple": list[Any]})
LogRow = dict[str, float | int | None]


class RngRecord(TypedDict):
    """Every generator's state: torch's a tensor, numpy's and Python's tuples, CUDA's a list of tensors."""

    torch: TensorEntry
    numpy: TupleEntry
    python: TupleEntry
    cuda: NotRequired[list[TensorEntry]]


class BestRecord(TypedDict):
    mae: float
    epoch: int | None


class TrainingStateRecord(TypedDict):
    """``state.json`` of a training checkpoint as the trainer writes it."""

    format: int
    epoch: Count
    step_in_epoch: Count
    global_step: Count
    optimizer: dict[str, Any]
    scaler: dict[str, Any]
    rng: RngRecord
    best: BestRecord
    history: list[LogRow]
    train_log: list[LogRow]
    config: NotRequired[dict[str, Any]]
