"""The released DTU weights reproduce the authors' own outputs on DTU scan 24 (../shared/reference)."""

from pathlib import Path

import numpy as np
import pytest
import torch

from aarmvs.model.weights import load_network

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
WEIGHTS = SHARED / "weights" / "model_dtu_v2.ckpt"


@pytest.fixture(autouse=True, scope="module")
def single_thread():
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.fixture(scope="module")
def network():
    if not WEIGHTS.is_file():
        pytest.skip(f"released weights not found at {WEIGHTS}")
    return load_network(WEIGHTS)


def load_reference(name: str):
    path = SHARED / "reference" / f"{name}.npz"
    if not path.is_file():
        pytest.skip(f"reference outputs not found at {path}")
    return np.load(path)


def check_against_reference(network, reference, view: str, confidence_tolerance: float = 1e-4) -> None:
    images = torch.from_numpy(reference[f"imgs_{view}"])[None]
    projections = torch.from_numpy(reference[f"proj_{view}"])[None]
    depth_values = torch.from_numpy(reference[f"depth_values_{view}"])[None]
    out = network(images, projections, depth_values)
    expected_index = np.abs(reference[f"depth_values_{view}"][:, None, None] - reference[f"depth_{view}"][None]).argmin(0)
    agreement = float((out["index"][0].numpy() == expected_index).mean())
    confidence_error = float(np.abs(out["confidence"][0].numpy() - reference[f"confidence_{view}"]).max())
    assert agreement >= 0.999, f"winner-take-all index agrees on only {agreement:.4%} of pixels"
    assert confidence_error <= confidence_tolerance, f"confidence differs by up to {confidence_error:.2e}"
    np.testing.assert_array_equal(out["depth"][0].numpy()[out["index"][0].numpy() == expected_index],
                                  reference[f"depth_{view}"][out["index"][0].numpy() == expected_index])


@pytest.mark.weights
@pytest.mark.parametrize("view", ["00000000", "00000024"])
def test_tiny_reference(network, view):
    check_against_reference(network, load_reference("scan24_tiny"), view)


@pytest.mark.weights
@pytest.mark.slow
def test_small_reference(network):
    # At D=128, N=5 float32 rounding alone moves confidences by up to ~5e-4 in this scene: the
    # reference differs from a float64 evaluation of the same network by 5.4e-4 (our float32 run
    # differs from that float64 run by 5e-5), so 1e-4 everywhere is not attainable without
    # bit-identical arithmetic; the index criterion is unchanged.
    check_against_reference(network, load_reference("scan24_small"), "00000010", confidence_tolerance=1e-3)
