"""The visible label style: a network of its own, trained from the NAC-style one on synthetic patches, stored and
loaded beside it with its own calibration and cut."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from fixtures.cnn_sources import noise_sources

from catalog.detect.cnn import DEFAULT_WEIGHTS, CnnDetector, InferenceConfig
from catalog.detect.cnn.calibration import Calibration
from catalog.detect.cnn.detector import bundle_config, load_bundle, style_weights_name
from catalog.detect.cnn.model import CraterNet, ModelConfig
from catalog.detect.cnn.sampler import SamplerConfig
from catalog.detect.train import TrainConfig, VisibleStyleConfig, train_visible_style


def _net() -> CraterNet:
    torch.set_num_threads(1)  # one reduction order for every forward pass of a test
    torch.manual_seed(0)
    return CraterNet(ModelConfig()).eval()


def _train(net: CraterNet, steps: int = 200) -> tuple[CraterNet, dict]:
    config = TrainConfig(batch=2, bfloat16=False, visible_style=VisibleStyleConfig(steps=steps, lr=3e-2))
    return train_visible_style(net, noise_sources(5), config, SamplerConfig(patch_px=64))


def test_the_style_network_is_a_trained_copy_and_the_nac_network_is_untouched() -> None:
    net = _net()
    before = {k: v.clone() for k, v in net.state_dict().items()}
    visible, log = _train(net)
    assert all(torch.equal(v, net.state_dict()[k]) for k, v in before.items())
    assert visible is not net and not visible.training
    assert set(visible.state_dict()) == set(before)
    assert not torch.equal(visible.heatmap.weight, net.heatmap.weight)
    assert not torch.equal(visible.enc1[0][0].weight, net.enc1[0][0].weight)   # the body learns too
    losses = [h["heat"] for h in log["history"]]
    assert log["steps_run"] == 200 and len(losses) == 2 and losses[-1] < losses[0]


def test_the_style_network_is_seeded() -> None:
    a, _ = _train(_net(), steps=20)
    b, _ = _train(_net(), steps=20)
    assert all(torch.equal(v, b.state_dict()[k]) for k, v in a.state_dict().items())


def test_the_style_network_needs_synthetic_images() -> None:
    with pytest.raises(ValueError, match="synthetic training images"):
        train_visible_style(_net(), [], TrainConfig())


def _save(net: CraterNet, folder, styles=None, visible: CraterNet | None = None) -> str:
    weights = folder / "crater_cnn.pt"
    torch.save(net.state_dict(), weights)
    if visible is not None:
        torch.save(visible.state_dict(), folder / style_weights_name("visible"))
    bundle = bundle_config(net.config, InferenceConfig(min_confidence=0.3), Calibration(2.0, 0.5, -1.0), {}, styles)
    (folder / "config.json").write_text(json.dumps(bundle))
    return weights


def test_detector_loads_each_style_with_its_network_calibration_and_cut(tmp_path) -> None:
    net = _net()
    visible_net, _ = _train(net, steps=5)
    weights = _save(net, tmp_path, {"visible": (Calibration(1.5, 0.2, 0.1), 0.45)}, visible_net)
    assert json.loads((tmp_path / "config.json").read_text())["label_styles"]["visible"]["weights"] \
        == "crater_cnn_visible.pt"
    nac, visible = CnnDetector(weights), CnnDetector(weights, label_style="visible")
    assert (nac.calibration, nac.config.min_confidence) == (Calibration(2.0, 0.5, -1.0), 0.3)
    assert (visible.calibration, visible.config.min_confidence) == (Calibration(1.5, 0.2, 0.1), 0.45)
    assert visible.label_style == "visible"
    x = torch.randn(1, 1, 48, 64)
    with torch.inference_mode():
        assert torch.allclose(visible.net(x), visible_net(x), atol=1e-4, rtol=1e-4)
        assert torch.allclose(nac.net(x), net(x), atol=1e-4, rtol=1e-4)
        assert not torch.allclose(visible.net(x), nac.net(x), atol=1e-3)
    image = np.random.default_rng(0).normal(0.5, 0.1, (64, 64))
    assert list(visible.detect(image, 0.5).columns) == list(nac.detect(image, 0.5).columns)


def test_weights_without_the_style_name_their_config(tmp_path) -> None:
    weights = _save(_net(), tmp_path)
    with pytest.raises(ValueError, match=r"config\.json: no label style 'visible'.*make train"):
        CnnDetector(weights, label_style="visible")


def test_a_missing_style_network_names_its_file(tmp_path) -> None:
    weights = _save(_net(), tmp_path, {"visible": (Calibration(), 0.4)})
    with pytest.raises(FileNotFoundError, match=r"crater_cnn_visible\.pt: crater CNN weights not found"):
        CnnDetector(weights, label_style="visible")


@pytest.mark.skipif(not DEFAULT_WEIGHTS.is_file(), reason="no committed weights (run `make train`)")
def test_committed_weights_carry_a_calibrated_visible_style() -> None:
    _, bundle = load_bundle(DEFAULT_WEIGHTS)
    style = bundle["label_styles"]["visible"]
    assert (DEFAULT_WEIGHTS.parent / style["weights"]).is_file()
    assert 0.0 < style["min_confidence"] < 1.0 and style["calibration"] != bundle["calibration"]
    assert bundle["validation"]["visible"]["f1"] > 0.5
