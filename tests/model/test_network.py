"""The network in all layouts and ablations: shapes, gradients, streaming vs full softmax, bf16, errors."""

import numpy as np
import pytest
import torch

from aarmvs.errors import AarmvsError
from aarmvs.geometry.camera import Camera
from aarmvs.model.network_config import NetworkConfig
from aarmvs.model.inference import InferenceSettings
from aarmvs.model.network import AARMVSNet
from aarmvs.model.weights import parameter_counts

WIDTH, HEIGHT = 24, 16


pytestmark = pytest.mark.usefixtures("single_thread")


def tiny_inputs(batch=1, views=3, depths=4, seed=0):
    """Random images, a small rig of cameras looking at depth ~4 and linear hypotheses."""
    generator = torch.Generator().manual_seed(seed)
    images = torch.randn(batch, views, 3, HEIGHT, WIDTH, generator=generator)
    K = np.array([[20.0, 0, WIDTH / 2], [0, 20.0, HEIGHT / 2], [0, 0, 1]])
    cameras = [Camera(K, np.eye(3), np.array([-0.3 * v, 0.05 * v, 0.0]), WIDTH, HEIGHT) for v in range(views)]
    projections = torch.from_numpy(np.stack([c.projection for c in cameras])).float().expand(batch, views, 4, 4)
    depth_values = torch.linspace(3.0, 5.0, depths).expand(batch, depths)
    return images, projections.contiguous(), depth_values.contiguous()


CONFIGS = [
    NetworkConfig("v2"),
    NetworkConfig("paper"),
    NetworkConfig("v2", intra_view_aa=False),
    NetworkConfig("v2", inter_view_aa=False),
    NetworkConfig("paper", intra_view_aa=False, inter_view_aa=False),
]


@pytest.mark.parametrize("config", CONFIGS, ids=lambda c: f"{c.layout}-intra{int(c.intra_view_aa)}-inter{int(c.inter_view_aa)}")
def test_every_variant_runs_forward_and_backward(config):
    torch.manual_seed(0)
    model = AARMVSNet(config)
    images, projections, depth_values = tiny_inputs(batch=2)
    assert model.extract_features(images).shape == (2, 3, 32, HEIGHT, WIDTH)
    model.train()
    log_probs = model.log_probabilities(images, projections, depth_values)
    assert log_probs.shape == (2, 4, HEIGHT, WIDTH)
    torch.testing.assert_close(log_probs.exp().sum(1), torch.ones(2, HEIGHT, WIDTH))
    log_probs[:, 1].mean().neg().backward()
    missing = [name for name, p in model.named_parameters() if p.grad is None]
    # With zero-initialised offsets/modulation branches every parameter still gets a gradient.
    assert not missing
    model.eval()
    out = model(images, projections, depth_values)
    assert out["depth"].shape == out["confidence"].shape == out["index"].shape == (2, HEIGHT, WIDTH)
    assert not out["depth"].requires_grad


def test_parameter_counts_of_the_released_layout():
    counts = parameter_counts(AARMVSNet(NetworkConfig("v2")))
    assert counts["total"] == 187203
    assert counts == {"feature": 77233, "omega": 1225, "cost_regularization": 108745, "total": 187203}
    assert "omega" not in parameter_counts(AARMVSNet(NetworkConfig("v2", inter_view_aa=False)))


def test_streaming_inference_equals_the_full_softmax():
    torch.manual_seed(3)
    model = AARMVSNet().eval()
    images, projections, depth_values = tiny_inputs(views=4, depths=6)
    out = model(images, projections, depth_values)
    with torch.no_grad():
        probabilities = model.log_probabilities(images, projections, depth_values).exp()
    confidence, index = probabilities.max(dim=1)
    assert torch.equal(out["index"], index)
    torch.testing.assert_close(out["confidence"], confidence, atol=1e-6, rtol=1e-5)
    torch.testing.assert_close(out["depth"], depth_values[0][index])


def test_any_number_of_views_and_per_pixel_hypotheses():
    torch.manual_seed(4)
    model = AARMVSNet().eval()
    for views in (2, 5):
        images, projections, depth_values = tiny_inputs(views=views)
        assert model(images, projections, depth_values)["depth"].shape == (1, HEIGHT, WIDTH)
    images, projections, depth_values = tiny_inputs()
    per_pixel = depth_values[:, :, None, None].expand(1, 4, HEIGHT, WIDTH).contiguous()
    flat, dense = model(images, projections, depth_values), model(images, projections, per_pixel)
    assert torch.equal(flat["index"], dense["index"])
    torch.testing.assert_close(flat["confidence"], dense["confidence"])


def test_bfloat16_autocast_on_cpu_runs_and_stays_close():
    torch.manual_seed(5)
    model = AARMVSNet().eval()
    images, projections, depth_values = tiny_inputs()
    reference = model(images, projections, depth_values)
    low = model(images, projections, depth_values, InferenceSettings(dtype=torch.bfloat16))
    assert torch.isfinite(low["confidence"]).all() and low["confidence"].dtype == torch.float32
    assert (low["confidence"] - reference["confidence"]).abs().max() < 0.1


def test_bad_inputs_raise_user_errors():
    model = AARMVSNet().eval()
    images, projections, depth_values = tiny_inputs()
    with pytest.raises(AarmvsError, match="multiple of 4"):
        model(images[..., :-2], projections, depth_values)
    with pytest.raises(AarmvsError, match="V>=2"):
        model(images[:, :1], projections[:, :1], depth_values)
    with pytest.raises(AarmvsError, match="projections"):
        model(images, projections[:, :2], depth_values)
    with pytest.raises(AarmvsError):
        NetworkConfig("v3").validate()
