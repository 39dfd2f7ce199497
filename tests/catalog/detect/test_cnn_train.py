"""Training loop smoke test (a few seeded steps on a tiny sampler, float32 and bfloat16 autocast) and the bundle
write's failure path."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from fixtures.cnn_sources import noise_sources

from catalog.detect.cnn.detector import InferenceConfig, native_bfloat16
from catalog.detect.cnn.model import CraterNet, ModelConfig
from catalog.detect.cnn.sampler import PatchSampler, SamplerConfig
from catalog.detect.cnn.sources import Source
from catalog.detect.cnn.synthetic import SynthConfig
from catalog.detect.train import TrainConfig, TrainedNetworks, save_calibrated_bundle, train_network


def noise_sampler(seed: int) -> PatchSampler:
    """A seeded sampler over one 200 px noise image with 12 labelled circles (training-loop tests)."""
    rng = np.random.default_rng(seed)
    image = rng.normal(0.5, 0.05, (200, 200)).astype(np.float32)
    craters = np.column_stack([rng.uniform(20, 180, 12), rng.uniform(20, 180, 12), rng.uniform(8, 30, 12)])
    return PatchSampler([Source(name="noise", image=image, craters=craters.astype(np.float32), kind="sim")],
                        ModelConfig(), SamplerConfig(patch_px=64), seed=seed)


@pytest.mark.parametrize("bfloat16", [False, pytest.param(True, marks=pytest.mark.skipif(
    not native_bfloat16(), reason="CPU without native bfloat16"))])
def test_a_few_steps_run_log_and_are_seeded(bfloat16: bool) -> None:
    config = TrainConfig(steps=4, batch=2, seed=5, bfloat16=bfloat16)
    torch.set_num_threads(1)
    (net, log), (again, _) = (train_network(noise_sampler(5), ModelConfig(), config) for _ in range(2))
    assert log["steps_run"] == 4 and len(log["history"]) == 1
    assert np.isfinite(log["history"][0]["heat"]) and not net.training
    for a, b in zip(net.state_dict().values(), again.state_dict().values()):
        assert torch.equal(a, b)  # same seed, same thread count: bit-identical weights


def test_weight_moving_average_is_seeded_and_replaces_the_last_weights() -> None:
    torch.set_num_threads(1)
    last, _ = train_network(noise_sampler(3), ModelConfig(), TrainConfig(steps=4, batch=2, seed=3, bfloat16=False,
                                                                         ema_decay=0.0))
    runs = [train_network(noise_sampler(3), ModelConfig(), TrainConfig(steps=4, batch=2, seed=3, bfloat16=False,
                                                                       ema_decay=0.5))[0] for _ in range(2)]
    for name, value in runs[0].state_dict().items():
        assert torch.equal(value, runs[1].state_dict()[name])
    averaged = {n: v for n, v in runs[0].state_dict().items() if v.is_floating_point()}
    # every float tensor (weights and batch-norm statistics) is averaged, so none equals the last step's
    moved = [n for n, v in averaged.items() if not torch.equal(v, last.state_dict()[n])]
    assert len(moved) == len(averaged)
    assert not runs[0].training


def test_a_failed_calibration_leaves_the_bundle_in_place(tmp_path: Path) -> None:
    """An untrained network finds too few craters to calibrate: one clear ValueError, the previous bundle in the
    output folder untouched and no staging files left behind."""
    torch.manual_seed(0)
    net = CraterNet(ModelConfig()).eval()
    previous = {"config.json": "previous config", "crater_cnn.pt": "previous weights"}
    for name, text in previous.items():
        (tmp_path / name).write_text(text)
    trained = TrainedNetworks(net=net, visible_net=None, model_config=ModelConfig(), log={})
    with pytest.raises(ValueError, match="calibration"):
        save_calibrated_bundle(tmp_path, trained, InferenceConfig(flip_tta=False), {}, noise_sources(7),
                               TrainConfig(), tmp_path / "cache", SynthConfig())
    assert {p.name: p.read_text() for p in tmp_path.iterdir()} == previous
