"""Visible-style heatmap head: a second 1x1 heatmap head fitted on synthetic patches, body frozen.

The trained network's heatmap follows the human NAC labels, which skip faint, subdued craters (its last training
stage is a fine-tune on the real tiles), while the synthetic sites are scored on every crater whose apparent
depth / D is at least 0.05 (``catalog.detect.label_styles``). This stage gives the network a second heatmap head
for that convention (``CraterNet.add_visible_head``: a copy of the NAC head to start from) and fits it alone on
synthetic patches with the training scale jitter (the head serves every pyramid level), everything else frozen:
the NAC head, sizes and offsets stay bit for bit what they were. Its calibration and confidence cut are fitted
afterwards on synthetic images that neither training nor evaluation uses (``VisibleHeadConfig.calibration_seeds``).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from catalog.detect.cnn.head_fit import fit_parameters
from catalog.detect.cnn.loss import focal_heatmap_loss
from catalog.detect.cnn.model import CraterNet
from catalog.detect.cnn.sampler import PatchSampler, SamplerConfig
from catalog.detect.cnn.sources import Source


@dataclass(frozen=True)
class VisibleHeadConfig:
    """steps: AdamW steps (800; 0 = no visible-style head). lr: peak learning rate of their one-cycle schedule
    (1e-3). batch: synthetic patches per step (16). calibration_seeds: [first, stop) of the synthetic images the
    style's calibration and confidence cut are fitted on ((64, 80): after the training images 0-63, before the
    CNN's own held-out images 1000-1011; the evaluation's sim sites are drawn by another generator)."""

    steps: int = 800
    lr: float = 1e-3
    batch: int = 16
    calibration_seeds: tuple[int, int] = (64, 80)


def fit_visible_head(net: CraterNet, sim_sources: list[Source], config: VisibleHeadConfig = VisibleHeadConfig(),
                     sampler_config: SamplerConfig = SamplerConfig(), seed: int = 3) -> dict:
    """Add the "visible" heatmap head to ``net`` (in place) and fit it by the focal heatmap loss on patches of
    ``sim_sources`` (synthetic images labelled by the visible-truth rule) drawn with ``sampler_config``; the rest
    of ``net`` stays frozen in eval mode. Float32, seeded by ``seed``. Returns a log with the mean loss every 100
    steps."""
    if not sim_sources:
        raise ValueError("sim_sources: the visible-style head needs synthetic training images")
    net.add_visible_head()
    sampler = PatchSampler(sim_sources, net.config, sampler_config, seed=seed)
    torch.manual_seed(seed)
    net.eval()
    head = net.visible_heatmap

    def batch_loss() -> torch.Tensor:
        batch = sampler.batch(config.batch)
        with torch.no_grad():
            features = net.features(batch["image"])
        return focal_heatmap_loss(head(features), batch["heat"], batch["heat_weight"])

    return fit_parameters(head.parameters(), batch_loss, config.steps, config.lr, "heat_loss")
