"""The fused inference engine equals the module-by-module reference path, piece by piece and whole."""

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from aarmvs.errors import AarmvsError
from aarmvs.geometry.camera import Camera
from aarmvs.geometry.warp import plane_sweep_geometry, warp_with_geometry
from aarmvs.model.aggregation import ViewReweighting
from aarmvs.model.network_config import NetworkConfig
from aarmvs.model.engines import fused as fused_engine
from aarmvs.model.engines.fused_modules import FastReweighting, FusedRecurrence
from aarmvs.model.engines.gather import bilinear_taps, gather_warp, padded_feature_table
from aarmvs.model.engines.pixel_major import nchw_view, pixel_group_norm, pixel_view, planar_group_norm
from aarmvs.model.inference import InferenceSettings
from aarmvs.model.network import AARMVSNet
from aarmvs.model.regularization import ConvLSTMCell, RecurrentRegularization

WIDTH, HEIGHT = 24, 16


pytestmark = pytest.mark.usefixtures("single_thread")


def rig(views: int, width: int = WIDTH, height: int = HEIGHT, turn: float = 0.0) -> torch.Tensor:
    """Projections ``(views, 4, 4)``: cameras moved sideways (and turned by ``turn`` radians each)."""
    K = np.array([[20.0, 0, width / 2], [0, 20.0, height / 2], [0, 0, 1]])
    cameras = []
    for v in range(views):
        c, s = np.cos(turn * v), np.sin(turn * v)
        R = np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
        cameras.append(Camera(K, R, np.array([-0.3 * v, 0.05 * v, 0.0]), width, height))
    return torch.from_numpy(np.stack([camera.projection for camera in cameras])).float()


def engine_inputs(views=3, depths=5, seed=0):
    generator = torch.Generator().manual_seed(seed)
    features = torch.randn(1, views, 32, HEIGHT, WIDTH, generator=generator)
    return features, rig(views)[None], torch.linspace(3.0, 5.0, depths)[None]


@pytest.mark.parametrize("turn", [0.0, 0.9])  # 0.9 rad: part of the plane is behind the source camera
def test_gather_warp_equals_grid_sample(turn):
    generator = torch.Generator().manual_seed(1)
    features = torch.randn(3, 5, HEIGHT, WIDTH, generator=generator)
    projections = rig(4, turn=turn)
    geometry = plane_sweep_geometry(projections[1:], projections[:1].expand(3, 4, 4), HEIGHT, WIDTH)
    table = padded_feature_table(features)
    for depth in (torch.tensor([0.5, 4.0, 40.0]), 0.2 + 6 * torch.rand(3, HEIGHT, WIDTH, generator=generator)):
        expected = warp_with_geometry(features, geometry, depth)
        index, weight = bilinear_taps(geometry, depth)
        warped = gather_warp(table, index.flatten(0, 1), weight.flatten(0, 1))
        warped = warped.view(3, HEIGHT, WIDTH, 5).permute(0, 3, 1, 2)
        assert (expected != 0).any() and (expected == 0).any()  # some samples fall outside
        torch.testing.assert_close(warped, expected, atol=2e-5, rtol=1e-5)


@pytest.mark.parametrize("layout", ["pixel", "planar"])
def test_fast_group_norms_equal_group_norm(layout):
    generator = torch.Generator().manual_seed(2)
    image = 3.0 + 2.0 * torch.randn(1, 16, 8, 12, generator=generator)
    weight, bias = torch.randn(16, generator=generator), torch.randn(16, generator=generator)
    for groups in (1, 2, 16):
        expected = F.group_norm(image, groups, weight, bias, 1e-5)
        if layout == "pixel":
            got = pixel_group_norm(image[0].permute(1, 2, 0).reshape(-1, 16), groups, weight, bias, 1e-5)
            assert torch.equal(pixel_view(nchw_view(got, 8, 12)), got)
            got = nchw_view(got, 8, 12)
        else:
            got = planar_group_norm(image[0].reshape(16, -1), groups, weight, bias, 1e-5).view(1, 16, 8, 12)
        torch.testing.assert_close(got, expected, atol=1e-5, rtol=1e-5)


def test_fused_recurrence_equals_the_module_over_several_steps():
    torch.manual_seed(3)
    module = RecurrentRegularization().eval()
    fused = FusedRecurrence(module, HEIGHT, WIDTH, torch.float32, torch.device("cpu"))
    states = None
    with torch.no_grad():
        for step in range(4):
            cost = torch.rand(1, 32, HEIGHT, WIDTH)
            expected, states = module(cost, states)
            fused.cost_input.copy_(-cost[0].permute(1, 2, 0).reshape(-1, 32))
            torch.testing.assert_close(fused.step(), expected[0], atol=1e-5, rtol=1e-5, msg=f"step {step}")


@pytest.mark.parametrize("config", [NetworkConfig(), NetworkConfig(inter_view_aa=False)], ids=["inter-aa", "mean"])
def test_fused_engine_equals_the_reference_engine(config):
    torch.manual_seed(4)
    model = AARMVSNet(config).eval()
    features, projections, depth_values = engine_inputs(views=4)
    reference = model.infer_from_features(features, projections, depth_values, InferenceSettings(engine="reference"))
    fused = model.infer_from_features(features, projections, depth_values, InferenceSettings(engine="fused"))
    assert torch.equal(fused["index"], reference["index"])
    torch.testing.assert_close(fused["confidence"], reference["confidence"], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(fused["depth"], reference["depth"])


def test_block_gathering_and_batches_and_per_pixel_hypotheses(monkeypatch):
    torch.manual_seed(5)
    model = AARMVSNet().eval()
    features, projections, depth_values = engine_inputs(views=4, seed=1)
    whole = model.infer_from_features(features, projections, depth_values, InferenceSettings(engine="fused"))
    # Views bigger than the whole-view limit are gathered in blocks into one buffer, and the taps of
    # the 3 sources computed two views at a time (a group of 2, then of 1): same result.
    monkeypatch.setattr(fused_engine, "WHOLE_VIEW_ELEMENTS", 0)
    monkeypatch.setattr(fused_engine, "GATHER_BLOCK_ELEMENTS", 32 * 50)
    monkeypatch.setattr(fused_engine, "TAP_GROUP_PIXELS", 2 * HEIGHT * WIDTH)
    blocks = model.infer_from_features(features, projections, depth_values, InferenceSettings(engine="fused"))
    assert torch.equal(blocks["index"], whole["index"]) and torch.equal(blocks["confidence"], whole["confidence"])
    # A batch of two (the second item different) and per-pixel hypotheses.
    batch_features = torch.cat([features, features.flip(-1)])
    dense = depth_values[:, :, None, None].expand(2, -1, HEIGHT, WIDTH).contiguous()
    batched = model.infer_from_features(batch_features, projections.expand(2, -1, -1, -1), dense, InferenceSettings(engine="fused"))
    assert torch.equal(batched["index"][0], whole["index"][0])
    single = model.infer_from_features(features.flip(-1), projections, depth_values, InferenceSettings(engine="fused"))
    assert torch.equal(batched["index"][1], single["index"][0])


def test_bfloat16_engine_stays_close_to_float32():
    torch.manual_seed(6)
    model = AARMVSNet().eval()
    features, projections, depth_values = engine_inputs(views=3, depths=8, seed=2)
    full = model.infer_from_features(features, projections, depth_values, InferenceSettings(engine="fused"))
    low = model.infer_from_features(features, projections, depth_values, InferenceSettings(engine="fused", dtype=torch.bfloat16))
    assert low["confidence"].dtype == torch.float32
    assert float(((low["index"] - full["index"]).abs() <= 1).float().mean()) >= 0.95
    assert float((low["confidence"] - full["confidence"]).abs().max()) < 0.1


def test_engine_choice_and_step_compiler():
    model = AARMVSNet().eval()
    features, projections, depth_values = engine_inputs(depths=3)
    with pytest.raises(AarmvsError, match="engine"):
        model.infer_from_features(features, projections, depth_values, InferenceSettings(engine="fast"))
    with pytest.raises(AarmvsError, match="autograd"):
        model.train().infer_from_features(features, projections, depth_values, InferenceSettings(engine="fused"))
    model.eval()
    calls = []

    def counting_compiler(step):
        def wrapped(*args):
            calls.append(1)
            return step(*args)
        return wrapped

    plain = model.infer_from_features(features, projections, depth_values)
    for engine in ("fused", "reference"):
        settings = InferenceSettings(engine=engine, compiler=counting_compiler)
        wrapped = model.infer_from_features(features, projections, depth_values, settings)
        assert torch.equal(wrapped["index"], plain["index"])
        torch.testing.assert_close(wrapped["confidence"], plain["confidence"], atol=1e-5, rtol=1e-5)
    assert len(calls) == 2 * depth_values.shape[1]  # one wrapped call per hypothesis and engine


def test_per_view_features_equal_stacked_features():
    torch.manual_seed(7)
    model = AARMVSNet().eval()
    features, projections, depth_values = engine_inputs(views=3, seed=3)
    stacked = model.infer_from_features(features, projections, depth_values)
    for engine in ("fused", "reference"):
        per_view = model.infer_from_view_features(list(features[0]), projections, depth_values, InferenceSettings(engine=engine))
        assert torch.equal(per_view["index"], stacked["index"])
        torch.testing.assert_close(per_view["confidence"], stacked["confidence"], atol=1e-5, rtol=1e-5)
    with pytest.raises(AarmvsError, match="projections"):
        model.infer_from_view_features(list(features[0]), projections[:, :2], depth_values)


def test_fast_reweighting_equals_the_module():
    torch.manual_seed(7)
    module = ViewReweighting().eval()
    # Non-trivial GroupNorm affines, so that every parameter matters.
    for parameter in module.parameters():
        parameter.data.add_(0.1 * torch.randn_like(parameter))
    cost = torch.rand(1, 32, HEIGHT, WIDTH)
    pixels = cost[0].permute(1, 2, 0).reshape(-1, 32).contiguous()
    with torch.no_grad():
        expected = module(cost)[0, 0].reshape(-1, 1)
        got = FastReweighting(module, torch.float32, torch.device("cpu")).weights(pixels, HEIGHT, WIDTH)
        low = FastReweighting(module, torch.bfloat16, torch.device("cpu")).weights(pixels.bfloat16(), HEIGHT, WIDTH)
    assert got.shape == (HEIGHT * WIDTH, 1) and got.dtype == torch.float32
    torch.testing.assert_close(got, expected, atol=2e-6, rtol=1e-5)
    assert low.dtype == torch.float32 and float((low - expected).abs().max()) < 2e-2


def test_fused_engine_refuses_a_network_it_cannot_follow():
    features, projections, depth_values = engine_inputs(depths=2)
    model = AARMVSNet().eval()
    model.cost_regularization.cell_list[4] = ConvLSTMCell(32, 4)  # the score conv still reads 8 channels
    with pytest.raises(AarmvsError, match="cannot follow this network: the score conv"):
        model.infer_from_features(features, projections, depth_values, InferenceSettings(engine="fused"))
    model = AARMVSNet().eval()
    model.omega.reweight_network[2] = torch.nn.Conv2d(4, 1, kernel_size=3, padding=1)
    with pytest.raises(AarmvsError, match="cannot follow this network: the reweighting residual block and head"):
        model.infer_from_features(features, projections, depth_values, InferenceSettings(engine="fused"))
    # The reference engine computes such a network module by module.
    assert model.infer_from_features(features, projections, depth_values, InferenceSettings(engine="reference"))["depth"].shape == (1, HEIGHT, WIDTH)


def test_subnormals_are_flushed_only_inside_the_block():
    from aarmvs.model.inference import flushed_subnormals

    tiny, small = torch.tensor([1e-30]), torch.tensor([1e-10])
    with flushed_subnormals(True):
        assert float(tiny * small) == 0.0
    assert 0.0 < float(tiny * small) < 1.2e-38
    with flushed_subnormals(False):
        assert float(tiny * small) > 0.0
