"""Weights: legacy checkpoint reading, safetensors round trip, cache lookup, checked download, CLI."""

import hashlib
from pathlib import Path

import pytest
import torch

from aarmvs.cli import main as cli_main
from aarmvs.errors import AarmvsError
from aarmvs.model import weights as W
from aarmvs.model.network_config import NetworkConfig
from aarmvs.model.network import AARMVSNet
from tests.support import SHARED

SHARED_WEIGHTS = SHARED / "weights"


@pytest.fixture
def dtu_checkpoint() -> Path:
    path = SHARED_WEIGHTS / "model_dtu_v2.ckpt"
    if not path.is_file():
        pytest.skip(f"released weights not found at {path}")
    return path


@pytest.fixture
def empty_cache(tmp_path, monkeypatch) -> Path:
    monkeypatch.setenv(W.CACHE_ENV, str(tmp_path / "cache"))
    monkeypatch.delenv(W.BASE_URL_ENV, raising=False)
    return tmp_path / "cache" / "weights"


def test_released_checkpoint_loads_strictly_with_the_published_count(dtu_checkpoint):
    state = W.read_checkpoint(dtu_checkpoint)
    assert len(state) == 90 and sum(v.numel() for v in state.values()) == 187203
    model = W.load_network(dtu_checkpoint)
    assert not model.training
    torch.testing.assert_close(model.state_dict()["cost_regularization.conv_0.weight"], state["cost_regularization.conv_0.weight"])


def test_module_prefix_is_stripped(dtu_checkpoint, tmp_path):
    state = W.read_checkpoint(dtu_checkpoint)
    wrapped = tmp_path / "wrapped.ckpt"
    torch.save({"epoch": 0, "model": {f"module.{k}": v for k, v in state.items()}}, wrapped)
    model = W.load_network(wrapped)
    torch.testing.assert_close(model.state_dict()["feature.conv0.0.weight"], state["feature.conv0.0.weight"])


def test_convert_round_trip_keeps_every_tensor_and_the_config(dtu_checkpoint, tmp_path):
    output = W.convert_checkpoint(dtu_checkpoint, tmp_path / "dtu.safetensors")
    assert output.with_suffix(".json").is_file()
    state, config = W.read_safetensors(output)
    assert config == NetworkConfig()
    original = W.read_checkpoint(dtu_checkpoint)
    assert state.keys() == original.keys()
    for key in original:
        assert torch.equal(state[key], original[key]), key


def test_save_and_load_an_ablation_network(tmp_path):
    torch.manual_seed(0)
    config = NetworkConfig("paper", intra_view_aa=False, inter_view_aa=True)
    model = AARMVSNet(config)
    W.save_network(model, tmp_path / "ablation.safetensors")
    loaded = W.load_network(tmp_path / "ablation.safetensors")
    assert loaded.config == config
    for key, value in model.state_dict().items():
        assert torch.equal(loaded.state_dict()[key], value)


def test_mismatched_weights_name_the_file(dtu_checkpoint, tmp_path):
    with pytest.raises(AarmvsError, match="do not fit the paper network") as mismatch:
        W.load_network(dtu_checkpoint, config=NetworkConfig("paper"))
    # Which keys, the first few of them, and how many more: one line.
    assert "keys 18 unexpected (feature.intraAA." in str(mismatch.value) and "and 15 more)" in str(mismatch.value)
    assert "\n" not in str(mismatch.value)
    state = W.read_checkpoint(dtu_checkpoint)
    state.pop("cost_regularization.cell_list.0.conv.weight")
    with pytest.raises(AarmvsError, match=r"keys 1 missing \(cost_regularization\.cell_list\.0\.conv\.weight\)$"):
        W.build_loaded(state, NetworkConfig(), "edited")
    state = W.read_checkpoint(dtu_checkpoint)
    state["cost_regularization.cell_list.0.conv.bias"] = torch.zeros(3)
    with pytest.raises(AarmvsError, match=r"shapes differ: cost_regularization\.cell_list\.0\.conv\.bias \(3,\) "
                                          r"\(expected \(64,\)\)"):
        W.build_loaded(state, NetworkConfig(), "edited")
    bad = tmp_path / "garbage.ckpt"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(AarmvsError, match="garbage.ckpt"):
        W.load_network(bad)


def test_an_unreadable_pickle_is_one_line_without_torchs_advice(tmp_path):
    import os
    import pickle

    class RunsACommand:
        def __reduce__(self):
            return os.system, (f"touch {tmp_path / 'code-ran'}",)

    crafted = tmp_path / "crafted.ckpt"
    crafted.write_bytes(pickle.dumps({"model": RunsACommand()}, protocol=2))  # as torch.save writes
    with pytest.raises(AarmvsError) as refused:
        W.read_checkpoint(crafted)
    message = str(refused.value)
    assert message.startswith(f"{crafted}: not a readable PyTorch checkpoint (") and "posix.system" in message
    assert "\n" not in message and "weights_only" not in message and not (tmp_path / "code-ran").exists()


def test_missing_released_weights_say_how_to_get_them(empty_cache, monkeypatch):
    monkeypatch.setattr(W, "search_dirs", lambda: [empty_cache])
    with pytest.raises(AarmvsError) as error:
        W.load_network("blended")
    message = str(error.value)
    assert "aarmvs weights download blended" in message
    assert "https://github.com/QT-Zhu/AA-RMVSNet/raw/main/checkpoints/model_blended_v2.ckpt" in message


def test_download_from_a_local_url_verifies_and_fills_the_cache(dtu_checkpoint, empty_cache):
    path = W.download_weights("dtu", base_url=SHARED_WEIGHTS.as_uri() + "/")
    assert path == empty_cache / "model_dtu_v2.ckpt"
    assert hashlib.sha256(path.read_bytes()).hexdigest() == W.RELEASED["dtu"].sha256
    assert W.find_released("dtu") == path  # the cache comes first
    assert W.load_network("dtu") is not None


def test_download_with_a_wrong_checksum_saves_nothing(dtu_checkpoint, empty_cache, tmp_path, monkeypatch):
    impostor = tmp_path / "mirror" / "model_blended_v2.ckpt"
    impostor.parent.mkdir()
    impostor.write_bytes(dtu_checkpoint.read_bytes())  # right format, wrong file
    with pytest.raises(AarmvsError, match="does not match"):
        W.download_weights("blended", base_url=impostor.parent.as_uri())
    assert not empty_cache.exists() or not any(empty_cache.iterdir())


def test_unreachable_url_is_a_user_error(empty_cache, tmp_path):
    with pytest.raises(AarmvsError, match="download failed"):
        W.download_weights("dtu", base_url=(tmp_path / "nowhere").as_uri())


def test_cli_info_params_and_convert(dtu_checkpoint, tmp_path, capsys):
    assert cli_main(["weights", "info", str(dtu_checkpoint)]) == 0
    assert "total: 187,203" in capsys.readouterr().out
    assert cli_main(["weights", "params", "--layout", "paper"]) == 0
    assert "total: 134,851" in capsys.readouterr().out
    output = tmp_path / "out.safetensors"
    assert cli_main(["weights", "convert", str(dtu_checkpoint), str(output)]) == 0
    assert output.is_file()
    assert cli_main(["weights", "info", str(tmp_path / "absent.ckpt")]) == 2


def test_a_checkpoint_folder_loads_its_model_safetensors(tmp_path):
    torch.manual_seed(1)
    model = AARMVSNet(NetworkConfig("paper"))
    W.save_network(model, tmp_path / "best" / "model.safetensors")
    loaded = W.load_network(tmp_path / "best")
    assert loaded.config == model.config
    assert all(torch.equal(loaded.state_dict()[k], v) for k, v in model.state_dict().items())
