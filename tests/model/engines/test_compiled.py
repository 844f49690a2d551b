"""The compiled CPU kernels (numba) equal the fused engine's eager tensor operations."""

import logging
import subprocess
import sys

import numpy as np
import pytest
import torch

from aarmvs.errors import AarmvsError
from aarmvs.model import engines
from aarmvs.model.aggregation import ViewReweighting
from aarmvs.model.engines import compiled
from aarmvs.model.engines.compiled import as_array, resolve_kernels
from aarmvs.model.engines.fused_modules import FastReweighting, FusedRecurrence
from aarmvs.model.inference import InferenceSettings
from aarmvs.model.network import AARMVSNet
from aarmvs.model.regularization import RecurrentRegularization
from tests.model.engines.test_engines import HEIGHT, WIDTH, engine_inputs

pytest.importorskip("numba")
CPU = torch.device("cpu")
KERNELS = resolve_kernels("numba", CPU)

pytestmark = pytest.mark.usefixtures("single_thread")


def test_tanh_and_sigmoid_are_within_float32_rounding():
    from aarmvs.model.engines import numba_kernels

    x = np.linspace(-30, 30, 600001, dtype=np.float32)
    tanh, sigmoid = np.empty_like(x), np.empty_like(x)
    numba_kernels.transcendentals(x, tanh, sigmoid)
    exact = np.tanh(x.astype(np.float64))
    assert np.abs(tanh - exact).max() < 2.5e-7
    sigmoid_exact = 1 / (1 + np.exp(-x.astype(np.float64)))
    assert np.abs(sigmoid - sigmoid_exact).max() < 1.5e-7
    assert (np.abs(sigmoid - sigmoid_exact) / sigmoid_exact).max() < 1e-6  # relative too, for tiny gates
    assert np.all(np.abs(tanh) <= 1) and tanh[0] == -1 and tanh[-1] == 1


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_compiled_recurrence_equals_eager(dtype):
    torch.manual_seed(3)
    module = RecurrentRegularization().eval()
    eager = FusedRecurrence(module, HEIGHT, WIDTH, dtype, CPU)
    compiled = FusedRecurrence(module, HEIGHT, WIDTH, dtype, CPU, KERNELS)
    tolerance = 1e-5 if dtype == torch.float32 else 3e-2
    with torch.no_grad():
        for step in range(4):
            cost = -torch.rand(HEIGHT * WIDTH, 32)
            eager.cost_input.copy_(cost)
            compiled.cost_input.copy_(cost)
            expected, got = eager.step(), compiled.step()
            torch.testing.assert_close(got, expected, atol=tolerance, rtol=tolerance, msg=f"step {step}")
            for a, b in zip(eager.cells, compiled.cells):  # every buffer (inputs, skips, h) and cell state
                torch.testing.assert_close(b.buffer.float(), a.buffer.float(), atol=tolerance, rtol=tolerance)
                torch.testing.assert_close(b.cell, a.cell, atol=tolerance, rtol=tolerance)


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
def test_compiled_reweighting_accumulation_equals_eager(dtype):
    torch.manual_seed(7)
    module = ViewReweighting().eval()
    for parameter in module.parameters():
        parameter.data.add_(0.1 * torch.randn_like(parameter))
    costs = torch.rand(3, HEIGHT * WIDTH, 32)
    low = [None if dtype == torch.float32 else cost.to(dtype) for cost in costs]
    totals = []
    for kernels in (None, KERNELS):
        fast = FastReweighting(module, dtype, CPU, kernels)
        total = torch.empty(HEIGHT * WIDTH, 32)
        with torch.no_grad():
            for view, cost in enumerate(costs):
                fast.accumulate(cost, low[view], total, view == 0, HEIGHT, WIDTH)
        totals.append(total)
    torch.testing.assert_close(totals[1], totals[0], atol=2e-5, rtol=2e-5)


@pytest.mark.parametrize("views", [2, 4])  # one source view is the first and the last at once
def test_compiled_engine_equals_eager_engine(views):
    torch.manual_seed(4)
    model = AARMVSNet().eval()
    features, projections, depth_values = engine_inputs(views=views)
    dense = depth_values[:, :, None, None].expand(-1, -1, HEIGHT, WIDTH).contiguous()  # per-pixel hypotheses too
    for hypotheses in (depth_values, dense):
        outputs = {}
        for kernels in ("eager", "numba"):
            settings = InferenceSettings(engine="fused", kernels=kernels)
            outputs[kernels] = model.infer_from_features(features, projections, hypotheses, settings)
        assert torch.equal(outputs["numba"]["index"], outputs["eager"]["index"])
        torch.testing.assert_close(outputs["numba"]["confidence"], outputs["eager"]["confidence"], atol=1e-5, rtol=1e-5)
    low = model.infer_from_features(features, projections, depth_values, InferenceSettings(engine="fused", dtype=torch.bfloat16))
    assert float(((low["index"] - outputs["eager"]["index"]).abs() <= 1).float().mean()) >= 0.95


def test_compiled_refinement_state_gives_the_eager_window_probability():
    torch.manual_seed(5)
    model = AARMVSNet().eval()
    features, projections, depth_values = engine_inputs(views=3)
    outputs = {}
    for kernels in ("eager", "numba"):
        settings = InferenceSettings(engine="fused", kernels=kernels, refine="parabola")
        outputs[kernels] = model.infer_from_features(features, projections, depth_values, settings)
    window, winner = outputs["numba"]["window_confidence"], outputs["numba"]["confidence"]
    torch.testing.assert_close(window, outputs["eager"]["window_confidence"], atol=1e-5, rtol=1e-5)
    assert bool((window >= winner - 1e-6).all()) and bool((window <= 1 + 1e-6).all())


def test_bfloat16_bits_round_like_torch():
    values = torch.randn(10000) * 30
    bits = as_array(values.bfloat16())
    assert bits.dtype == np.uint16
    from aarmvs.model.engines import numba_kernels

    rounded = np.empty_like(bits)
    numba_kernels.to_bfloat16_bits(values.numpy(), rounded)
    assert np.array_equal(rounded, bits)


def test_kernel_choice():
    assert resolve_kernels("eager", CPU) is None
    assert resolve_kernels("auto", CPU) is KERNELS
    assert resolve_kernels("auto", torch.device("meta")) is None  # other devices: eager
    with pytest.raises(AarmvsError, match="kernels must be one of"):
        resolve_kernels("fast", CPU)
    with pytest.raises(AarmvsError, match="CPU only"):
        resolve_kernels("numba", torch.device("meta"))


def test_without_numba_the_eager_engine_runs_and_says_so_once(monkeypatch, caplog):
    """As where numba is not installed: importing it fails (here in this process, with the kernels module
    unloaded and the cached import result of :mod:`aarmvs.model.engines.compiled` emptied before and after)."""
    monkeypatch.setitem(sys.modules, "numba", None)
    monkeypatch.delitem(sys.modules, "aarmvs.model.engines.numba_kernels")
    monkeypatch.delattr(engines, "numba_kernels")
    compiled._numba_kernels.cache_clear()
    compiled._warn_once.cache_clear()
    try:
        model = AARMVSNet().eval()
        features, projections, depth_values = engine_inputs(depths=2)
        with caplog.at_level(logging.WARNING, logger=compiled.__name__):
            for _ in range(2):
                out = model.infer_from_features(features, projections, depth_values)
    finally:
        compiled._numba_kernels.cache_clear()
        compiled._warn_once.cache_clear()
    assert tuple(out["depth"].shape) == (1, HEIGHT, WIDTH)
    lines = [record.getMessage() for record in caplog.records if "compiled CPU kernels unavailable" in record.getMessage()]
    assert len(lines) == 1 and "eager tensor operations" in lines[0]


def test_warm_up_loads_the_kernels_of_its_dtype_float32_then_bfloat16():
    """One fresh process (none loaded yet) warms up float32, then bfloat16: each adds the cell update of its
    own dtype (bfloat16's buffers as uint16 bits), float32's none of bfloat16's."""
    script = (
        "import torch\n"
        "from aarmvs.model.engines import numba_kernels\n"
        "from aarmvs.model.inference import InferenceSettings\n"
        "from aarmvs.model.network import AARMVSNet\n"
        "from aarmvs.pipeline.depth.predictor import DepthPredictor\n"
        "assert not numba_kernels.lstm_update.signatures\n"
        "before = []\n"
        "for dtype in (torch.float32, torch.bfloat16):\n"
        "    DepthPredictor(AARMVSNet(), torch.device('cpu'), InferenceSettings(dtype=dtype)).warm_up()\n"
        "    added = [s for s in numba_kernels.lstm_update.signatures if s not in before]\n"
        "    print(' '.join(str(s) for s in added) or '-', end='|')\n"
        "    before += added\n"
    )
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert result.returncode == 0, result.stderr
    float32, bfloat16, _ = result.stdout.split("|")
    assert "uint16" not in float32 and "float32" in float32
    assert "uint16" in bfloat16 and "float32" in bfloat16


@pytest.mark.parametrize("refine", ["none", "parabola", "window"])
def test_compiled_online_softmax_equals_eager(refine):
    from aarmvs.model.streaming import OnlineSoftmaxArgmax

    generator = torch.Generator().manual_seed(5)
    scores = (4 * torch.randn(1, 24, 7, 9, generator=generator)).round()  # rounded: many ties
    scores[0, 5, 0, 0] = 1e30  # an extreme winner
    streams = [OnlineSoftmaxArgmax(refine, kernels) for kernels in (None, KERNELS)]
    for d in range(scores.shape[1]):
        for stream in streams:
            stream.update(scores[:, d])
    (eager_index, eager_probability), (index, probability) = (stream.result() for stream in streams)
    assert torch.equal(index, eager_index)
    torch.testing.assert_close(probability, eager_probability, atol=1e-6, rtol=1e-6)
    if refine == "none":
        assert streams[1].offset() is None
    else:
        torch.testing.assert_close(streams[1].offset(), streams[0].offset(), atol=1e-5, rtol=1e-5)


def test_warp_taps_stay_inside_the_table_when_the_arithmetic_overflows():
    """A ray times a depth of inf * 0 is NaN: its corner lands on the border, not outside the table."""
    from aarmvs.model.engines import numba_kernels

    width, height, view_rows = 6, 4, 100
    rays = np.ones((3, width * height), np.float32)
    rays[0, 5] = np.inf  # x = inf * 0 = NaN at depth 0, z = 1: in front
    rays[1, 7] = np.nan
    trans = np.array([0.0, 0.0, 1.0], np.float32)
    first_row = np.empty(width * height, np.int64)
    weights = np.empty((4, width * height), np.float32)
    numba_kernels.bilinear_taps(rays, trans, np.zeros(1, np.float32), width, height, view_rows, first_row, weights)
    assert first_row.min() >= view_rows and first_row.max() < view_rows + (height + 2) * (width + 2) - (width + 3)
    assert (first_row[5] - view_rows) % (width + 2) == 0  # x on the border column (-1)
