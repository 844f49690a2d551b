"""The released DTU weights reproduce the authors' own outputs on DTU scan 24 (../shared/reference)."""


import copy

import numpy as np
import pytest
import torch

from aarmvs.model.inference import InferenceSettings
from aarmvs.model.weights import load_network
from tests.support import SHARED

WEIGHTS = SHARED / "weights" / "model_dtu_v2.ckpt"

#: Two float32 computations of one network differ by up to twice the rounding of each: both are within
#: 1e-4 of the float64 one (tested below), so within 2e-4 of each other on any CPU.
FLOAT32_TWO_WAYS = 2e-4


#: The network's float32 outputs on each stored input are computed once (``forward``) and checked against
#: every reference that holds them: the tests of one input share a worker (one xdist group per tiny view,
#: one for the small reference), so that two workers split the module without computing an input twice.
pytestmark = [pytest.mark.usefixtures("single_thread")]
TINY_VIEWS = [pytest.param(view, marks=pytest.mark.xdist_group(f"reference-{view}")) for view in ("00000000", "00000024")]
SMALL_GROUP = pytest.mark.xdist_group("reference-small")


@pytest.fixture(scope="module")
def network():
    if not WEIGHTS.is_file():
        pytest.skip(f"released weights not found at {WEIGHTS}")
    return load_network(WEIGHTS)


@pytest.fixture(scope="module")
def forward(network):
    """``forward(name, view)``: the network's float32 outputs on the inputs of ``view`` in the reference file
    ``name``, computed on the first call (the outputs do not depend on which test asks)."""
    outputs: dict[tuple[str, str], dict[str, torch.Tensor]] = {}

    def outputs_of(name: str, view: str) -> dict[str, torch.Tensor]:
        if (name, view) not in outputs:
            with torch.no_grad():
                outputs[name, view] = network(*reference_inputs(load_reference(name), view))
        return outputs[name, view]

    return outputs_of


def load_reference(name: str):
    path = SHARED / "reference" / f"{name}.npz"
    if not path.is_file():
        pytest.skip(f"reference outputs not found at {path}")
    return np.load(path)


def reference_inputs(reference, view: str, dtype: torch.dtype = torch.float32) -> tuple[torch.Tensor, ...]:
    """The stored network inputs of ``view``: images, projections, depth hypotheses (batch of one)."""
    return tuple(torch.from_numpy(reference[f"{key}_{view}"])[None].to(dtype) for key in ("imgs", "proj", "depth_values"))


def check_against_reference(
    forward, name: str, view: str, confidence_tolerance: float = 1e-4, mean_confidence_tolerance: float | None = None,
    outputs=None,
) -> None:
    """Our network on the inputs of the reference file ``name`` against the outputs in ``outputs`` (default:
    the file's own)."""
    reference = load_reference(name)
    outputs = reference if outputs is None else outputs
    out = forward(name, view)
    expected_index = np.abs(reference[f"depth_values_{view}"][:, None, None] - outputs[f"depth_{view}"][None]).argmin(0)
    agreement = float((out["index"][0].numpy() == expected_index).mean())
    confidence_errors = np.abs(out["confidence"][0].numpy() - outputs[f"confidence_{view}"])
    confidence_error = float(confidence_errors.max())
    assert agreement >= 0.999, f"winner-take-all index agrees on only {agreement:.4%} of pixels"
    assert confidence_error <= confidence_tolerance, f"confidence differs by up to {confidence_error:.2e}"
    if mean_confidence_tolerance is not None:
        mean_error = float(confidence_errors.mean())
        assert mean_error <= mean_confidence_tolerance, f"confidence differs by {mean_error:.2e} on average"
    np.testing.assert_array_equal(out["depth"][0].numpy()[out["index"][0].numpy() == expected_index],
                                  outputs[f"depth_{view}"][out["index"][0].numpy() == expected_index])


@pytest.mark.weights
@pytest.mark.parametrize("view", TINY_VIEWS)
def test_tiny_reference(forward, view):
    check_against_reference(forward, "scan24_tiny", view, confidence_tolerance=FLOAT32_TWO_WAYS)


@pytest.mark.weights
@pytest.mark.parametrize("view", TINY_VIEWS)
def test_tiny_reference_from_the_stored_arrays(forward, view):
    # The authors' code fed exactly the stored arrays: float32 rounding is the only difference left.
    outputs = load_reference("scan24_from_arrays")
    check_against_reference(forward, "scan24_tiny", view, outputs=outputs,
                            confidence_tolerance=FLOAT32_TWO_WAYS)


@pytest.mark.weights
@pytest.mark.parametrize("view", TINY_VIEWS)
def test_ours_and_the_authors_float32_lie_within_rounding_of_float64(network, forward, view):
    # Our network in float64 is the exact computation both float32 results round: the authors' outputs
    # and ours each lie within 1e-4 of it, whatever the CPU's vector width (AVX2 / AVX-512 / AMX
    # accumulate convolutions in different orders). Measured on view 24, AMD EPYC (Zen 1, AVX2): ours
    # 6.6e-5, the authors' 8.7e-5 from float64, 1.2e-4 from each other.
    reference = load_reference("scan24_tiny")
    with torch.no_grad():
        exact = copy.deepcopy(network).double()(*reference_inputs(reference, view, torch.float64))
    ours = forward("scan24_tiny", view)
    exact_confidence = exact["confidence"][0].numpy()
    for name, confidence in [("ours", ours["confidence"][0].numpy()),
                             ("the authors' (stored arrays)", load_reference("scan24_from_arrays")[f"confidence_{view}"]),
                             ("the authors' (their loader)", reference[f"confidence_{view}"])]:
        error = float(np.abs(confidence - exact_confidence).max())
        assert error <= 1e-4, f"{name} float32 confidence is {error:.2e} from float64"


@pytest.mark.weights
@pytest.mark.slow
@SMALL_GROUP
def test_small_reference_from_the_stored_arrays(forward):
    outputs = load_reference("scan24_from_arrays")
    check_against_reference(forward, "scan24_small", "00000010", outputs=outputs)


@pytest.mark.weights
@pytest.mark.slow
@SMALL_GROUP
def test_small_reference(forward):
    # The file's outputs came through the authors' data loader, whose channels-last strided image
    # arrays round differently from the stored contiguous ones: their own code on the stored arrays
    # is 5.1e-4 from this file (../shared/reference/README.md). Hence the looser bounds here; the
    # 1e-4 bound is checked against scan24_from_arrays above.
    check_against_reference(
        forward, "scan24_small", "00000010", confidence_tolerance=1e-3, mean_confidence_tolerance=5e-5
    )


@pytest.mark.weights
@pytest.mark.parametrize("view", TINY_VIEWS)
def test_bfloat16_stays_within_one_hypothesis_of_float32(network, forward, view):
    # The bf16 accuracy criterion on real scan 24 (the small reference, D=128, gives 98.9% and is
    # benchmarked instead: benchmarks/bench_inference.py). Measured here: 99.3% / 99.8% of
    # pixels, confidence within 0.010 on them; a bf16 score convolution gave 96.8% and 0.034.
    images, projections, depth_values = reference_inputs(load_reference("scan24_tiny"), view)
    full = forward("scan24_tiny", view)
    with torch.no_grad():
        features = network.extract_features(images)
        low = network.infer_from_features(features, projections, depth_values, InferenceSettings(dtype=torch.bfloat16))
    close = (low["index"] - full["index"]).abs() <= 1
    assert float(close.float().mean()) >= 0.99
    assert float((low["confidence"] - full["confidence"]).abs()[close].max()) <= 0.02
