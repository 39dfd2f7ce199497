"""The visible label style: a second heatmap head that leaves the NAC-style outputs alone, stored and loaded with
its own calibration and cut."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from catalog.detect.cnn import DEFAULT_WEIGHTS, CnnDetector, InferenceConfig
from catalog.detect.cnn.calibration import Calibration
from catalog.detect.cnn.detector import bundle_config, load_bundle
from catalog.detect.cnn.inference_net import InferenceNet
from catalog.detect.cnn.model import CraterNet, ModelConfig
from catalog.detect.cnn.sampler import SamplerConfig
from catalog.detect.cnn.sources import Source
from catalog.detect.cnn.visible_head import VisibleHeadConfig, fit_visible_head


def _sources() -> list[Source]:
    rng = np.random.default_rng(5)
    image = rng.normal(0.5, 0.05, (160, 160)).astype(np.float32)
    craters = np.column_stack([rng.uniform(15, 145, 16), rng.uniform(15, 145, 16), rng.uniform(8, 20, 16)])
    return [Source(name="noise", image=image, craters=craters.astype(np.float32), kind="sim")]


def _net() -> CraterNet:
    torch.set_num_threads(1)  # one reduction order for every forward pass of a test
    torch.manual_seed(0)
    return CraterNet(ModelConfig()).eval()


def _fit(net: CraterNet, steps: int = 200) -> dict:
    return fit_visible_head(net, _sources(), VisibleHeadConfig(steps=steps, lr=3e-2, batch=2),
                            SamplerConfig(patch_px=64), seed=3)


def test_only_the_new_head_is_fitted_and_its_loss_falls() -> None:
    net = _net()
    x = torch.randn(1, 1, 64, 64)
    with torch.no_grad():
        nac_before = net(x)
    before = {k: v.clone() for k, v in net.state_dict().items()}
    log = _fit(net)
    after = net.state_dict()
    assert net.config.visible_head and net.label_styles() == ("nac", "visible")
    assert {k for k in after if k not in before} == {"visible_heatmap.weight", "visible_heatmap.bias"}
    assert all(torch.equal(before[k], after[k]) for k in before)        # NAC head, sizes, body: untouched
    with torch.no_grad():
        assert torch.equal(net(x), nac_before)
        visible = net(x, "visible")
    assert torch.equal(visible[:, 1:], nac_before[:, 1:])                # sizes and offsets are shared
    assert not torch.equal(visible[:, :1], nac_before[:, :1])
    losses = [h["heat_loss"] for h in log["history"]]
    assert log["steps_run"] == 200 and len(losses) == 2 and losses[-1] < losses[0]


def test_the_fit_is_seeded_and_starts_from_the_nac_head() -> None:
    fresh = _net()
    fresh.add_visible_head()
    x = torch.randn(1, 1, 32, 32)
    with torch.no_grad():
        assert torch.equal(fresh(x, "visible"), fresh(x, "nac"))
    a, b = _net(), _net()
    _fit(a, steps=20), _fit(b, steps=20)
    assert all(torch.equal(v, b.state_dict()[k]) for k, v in a.state_dict().items())


def test_unknown_or_missing_styles_are_clear_errors() -> None:
    net = _net()
    with pytest.raises(ValueError, match="'visible' is not one of this network's styles"):
        net(torch.zeros(1, 1, 16, 16), "visible")
    with pytest.raises(ValueError, match="'sharp'"):
        CraterNet(ModelConfig(visible_head=True))(torch.zeros(1, 1, 16, 16), "sharp")
    with pytest.raises(ValueError):
        fit_visible_head(net, [])


def test_inference_graph_of_the_visible_style_matches_the_network() -> None:
    net = _net()
    _fit(net, steps=5)
    x = torch.randn(1, 1, 48, 64)
    with torch.inference_mode():
        assert torch.allclose(InferenceNet(net, "visible")(x), net(x, "visible"), atol=1e-4, rtol=1e-4)
        assert torch.allclose(InferenceNet(net)(x), net(x), atol=1e-4, rtol=1e-4)


def _save(net: CraterNet, folder, styles=None) -> str:
    weights = folder / "crater_cnn.pt"
    torch.save(net.state_dict(), weights)
    bundle = bundle_config(net.config, InferenceConfig(min_confidence=0.3), Calibration(2.0, 0.5, -1.0), {}, styles)
    (folder / "config.json").write_text(json.dumps(bundle))
    return weights


def test_detector_loads_each_style_with_its_calibration_and_cut(tmp_path) -> None:
    net = _net()
    _fit(net, steps=5)
    weights = _save(net, tmp_path, {"visible": (Calibration(1.5, 0.2, 0.1), 0.45)})
    nac, visible = CnnDetector(weights), CnnDetector(weights, label_style="visible")
    assert (nac.calibration, nac.config.min_confidence) == (Calibration(2.0, 0.5, -1.0), 0.3)
    assert (visible.calibration, visible.config.min_confidence) == (Calibration(1.5, 0.2, 0.1), 0.45)
    assert visible.label_style == "visible"
    image = np.random.default_rng(0).normal(0.5, 0.1, (64, 64))
    assert list(visible.detect(image, 0.5).columns) == list(nac.detect(image, 0.5).columns)


def test_weights_without_the_style_name_their_config(tmp_path) -> None:
    weights = _save(_net(), tmp_path)
    with pytest.raises(ValueError, match=r"config\.json: no label style 'visible'.*make train"):
        CnnDetector(weights, label_style="visible")


@pytest.mark.skipif(not DEFAULT_WEIGHTS.is_file(), reason="no committed weights (run `make train`)")
def test_committed_weights_carry_a_calibrated_visible_style() -> None:
    _, bundle = load_bundle(DEFAULT_WEIGHTS)
    assert bundle["model"]["visible_head"]
    style = bundle["label_styles"]["visible"]
    assert 0.0 < style["min_confidence"] < 1.0 and style["calibration"] != bundle["calibration"]
    assert bundle["validation"]["visible"]["f1"] > 0.5
