"""CraterNet shapes, config round trip, and the training loss on rendered targets."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from catalog.detect.cnn.loss import crater_loss
from catalog.detect.cnn.model import CraterNet, ModelConfig
from catalog.detect.cnn.targets import render_targets


@pytest.mark.parametrize("stride", [2, 4])
def test_forward_shape_on_tiny_input(stride: int) -> None:
    torch.manual_seed(0)
    net = CraterNet(ModelConfig(stride=stride)).eval()
    with torch.inference_mode():
        out = net(torch.randn(2, 1, 32, 48))
    assert out.shape == (2, 4, 32 // stride, 48 // stride)
    assert torch.isfinite(out).all()


def test_stride_4_drops_the_stride_2_layers() -> None:
    """The default output stride 4 has no full-resolution decoder: fewer layers than stride 2."""
    fine, coarse = CraterNet(ModelConfig(stride=2)), CraterNet(ModelConfig(stride=4))
    assert (len(fine.enc1), len(fine.lat), len(fine.smooth)) == (2, 4, 3)
    assert (len(coarse.enc1), len(coarse.lat), len(coarse.smooth)) == (1, 3, 2)
    with pytest.raises(ValueError, match="^stride"):
        ModelConfig(stride=8)


def test_config_round_trip() -> None:
    config = ModelConfig(widths=(8, 8, 16, 16), decoder_width=8, stride=2)
    assert ModelConfig.from_dict(config.to_dict()) == config
    assert CraterNet(config).eval()(torch.zeros(1, 1, 16, 16)).shape == (1, 4, 8, 8)


def test_loss_is_lower_for_the_target_than_for_a_blank_prediction() -> None:
    model = ModelConfig()
    t = render_targets(np.array([[20.0, 30.0, 10.0], [40.5, 12.25, 16.0]]), 64, model)
    batch = {"heat": torch.from_numpy(t.heat)[None, None], "heat_weight": torch.from_numpy(t.heat_weight)[None, None],
             "regression": torch.from_numpy(t.regression)[None],
             "regression_weight": torch.from_numpy(t.regression_weight)[None, None]}
    p = torch.from_numpy(t.heat).clamp(1e-3, 1 - 1e-3)
    perfect = torch.cat([torch.log(p / (1 - p))[None, None], batch["regression"]], dim=1)
    blank = torch.cat([torch.full_like(perfect[:, :1], -4.0), torch.zeros_like(perfect[:, 1:])], dim=1)
    good, parts = crater_loss(perfect, batch)
    bad, _ = crater_loss(blank, batch)
    assert parts["regression"] < 1e-6
    assert float(good) < 0.5 * float(bad)
