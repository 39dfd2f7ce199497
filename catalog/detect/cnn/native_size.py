"""Native-scale size fit: the network's log-diameter output refitted on patches at the sources' own resolution.

The training sampler's scale jitter (0.7-8 source pixels per patch pixel) is what teaches one set of weights every
pyramid level, but it also means that most of the 8-12 px craters the network learns sizes from are larger craters
box-averaged into the patch, crisper than a crater that is 8-12 px in its own image, which the sensor's blur
spreads. Level 0 of the pyramid sees only the latter, and the trained network read them ~10 % small on the real
NAC tiles (median detected / labelled diameter 0.89-0.91 at 8-12 px, training and validation tiles alike; a
longer fine-tune does not change it, since the training distribution is what it fits). This stage refits only the
log-diameter row of the 1x1 regression head on patches at scale 1 (real NAC patches only since round 14), everything
else frozen: the heatmap is untouched, the diameters move (and with them the confidences, through the size term of
the calibration that training refits afterwards).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import torch

from catalog.detect.cnn.model import CraterNet
from catalog.detect.cnn.sampler import PatchSampler, SamplerConfig
from catalog.detect.cnn.sources import Source


@dataclass(frozen=True)
class NativeSizeConfig:
    """steps: AdamW steps (600; 0 = skip the stage). lr: peak learning rate of their one-cycle schedule (1e-3).
    nac_fraction: share of real NAC patches, the rest synthetic (1.0: the NAC labels' convention, box widths). Round
    12 chose 0.5, so that the synthetic craters kept their rendered-crest sizes, because the NAC-style network also
    served the synthetic sites then; since round 14 they have a network of their own (``train_visible_style``).
    NAC validation tiles, fused, under the three protocols: 0.795 / 0.730 / 0.743 at 0.5, 0.794 / 0.754 / 0.743 at
    1.0 (8-12 px recall with detections under 8 px dropped 0.615 -> 0.698). batch: patches per step (16)."""

    steps: int = 600
    lr: float = 1e-3
    nac_fraction: float = 1.0
    batch: int = 16


def _log_diameter_l1(net: CraterNet, batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """Mean absolute log-diameter error over the supervised cells of ``batch``."""
    weight = batch["regression_weight"]
    predicted = net(batch["image"])[:, 1:2]
    return (torch.abs(predicted - batch["regression"][:, :1]) * weight).sum() / weight.sum().clamp(min=1.0)


def fit_native_size(net: CraterNet, sources: list[Source], config: NativeSizeConfig = NativeSizeConfig(),
                    sampler_config: SamplerConfig = SamplerConfig(), seed: int = 2) -> dict:
    """Refit the log-diameter row of ``net``'s regression head (in place) on ``sources`` patches sampled at scale
    1 with ``sampler_config``'s photometric augmentation; the rest of ``net`` stays frozen in eval mode (batch
    norms keep their statistics). Float32, seeded by ``seed``. Returns a log with the mean loss every 100 steps."""
    native = replace(sampler_config, scale_min=1.0, scale_max=1.0, small_scale_max=1.0)
    sampler = PatchSampler(sources, net.config, native, seed=seed)
    torch.manual_seed(seed)
    net.eval()
    for p in net.parameters():
        p.requires_grad_(False)
    head = net.regression  # the loss reaches only its log-diameter row; the offsets' rows get zero gradients
    head.weight.requires_grad_(True)
    head.bias.requires_grad_(True)
    opt = torch.optim.AdamW([head.weight, head.bias], lr=config.lr, weight_decay=0.0)
    sched = torch.optim.lr_scheduler.OneCycleLR(opt, max_lr=config.lr, total_steps=max(config.steps, 1),
                                                pct_start=0.1)
    history, running = [], []
    for step in range(config.steps):
        loss = _log_diameter_l1(net, sampler.batch(config.batch, nac_fraction=config.nac_fraction))
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        running.append(loss.item())
        if (step + 1) % 100 == 0 or step + 1 == config.steps:
            history.append({"step": step + 1, "log_diameter_l1": sum(running) / len(running)})
            running = []
    for p in net.parameters():
        p.requires_grad_(True)
    net.eval()
    return {"steps_run": config.steps, "history": history}
