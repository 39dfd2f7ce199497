"""The native-scale size fit moves only the log-diameter output, towards the labels, reproducibly."""
from __future__ import annotations

import torch
from fixtures.cnn_sources import noise_sources

from catalog.detect.cnn.model import CraterNet, ModelConfig
from catalog.detect.cnn.native_size import NativeSizeConfig, fit_native_size
from catalog.detect.cnn.sampler import SamplerConfig


def _oversized_net() -> CraterNet:
    """A fresh network whose log-diameter output starts 0.7 above the ~log(12 px) prior (2x too large)."""
    torch.manual_seed(0)
    net = CraterNet(ModelConfig())
    with torch.no_grad():
        net.regression.bias[0] += 0.7
    return net.eval()


def _fit(net: CraterNet, steps: int = 200) -> dict:
    torch.set_num_threads(1)
    return fit_native_size(net, noise_sources(4), NativeSizeConfig(steps=steps, lr=3e-2, batch=2),
                           SamplerConfig(patch_px=64), seed=3)


def test_only_the_log_diameter_row_moves_and_its_error_falls() -> None:
    net = _oversized_net()
    before = {k: v.clone() for k, v in net.state_dict().items()}
    log = _fit(net)
    after = net.state_dict()
    changed = {k for k in before if not torch.equal(before[k], after[k])}
    assert changed == {"regression.weight", "regression.bias"}
    assert torch.equal(before["regression.weight"][1:], after["regression.weight"][1:])  # offsets untouched
    assert torch.equal(before["regression.bias"][1:], after["regression.bias"][1:])
    assert after["regression.bias"][0] < before["regression.bias"][0]       # sizes pulled down to the labels
    errors = [h["log_diameter_l1"] for h in log["history"]]
    assert log["steps_run"] == 200 and len(errors) == 2 and errors[-1] < errors[0]
    assert not net.training and all(p.requires_grad for p in net.parameters())


def test_the_fit_is_seeded() -> None:
    a, b = _oversized_net(), _oversized_net()
    _fit(a, steps=20), _fit(b, steps=20)
    for name, value in a.state_dict().items():
        assert torch.equal(value, b.state_dict()[name])
