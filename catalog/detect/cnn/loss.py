"""Training loss of the crater network: CenterNet focal loss on the heatmap, L1 on the regression."""
from __future__ import annotations

import torch
from torch.nn import functional as F


def focal_heatmap_loss(logit: torch.Tensor, heat: torch.Tensor, weight: torch.Tensor,
                       alpha: float = 2.0, beta: float = 4.0) -> torch.Tensor:
    """Penalty-reduced focal loss (Law & Deng 2018, Zhou et al. 2019), normalised by the peak count.

    ``heat`` is the Gaussian target in [0, 1] (peaks == 1); ``weight`` zeroes ignored cells.
    """
    p = torch.sigmoid(logit).clamp(1e-4, 1.0 - 1e-4)
    is_peak = (heat >= 1.0 - 1e-6).float()
    pos = -F.logsigmoid(logit) * (1.0 - p) ** alpha * is_peak
    neg = -F.logsigmoid(-logit) * p ** alpha * (1.0 - heat) ** beta * (1.0 - is_peak) * weight
    return (pos.sum() + neg.sum()) / is_peak.sum().clamp(min=1.0)


def regression_loss(pred: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Mean L1 error of log D and the two offsets over the supervised cells."""
    return (torch.abs(pred - target) * weight).sum() / (3.0 * weight.sum()).clamp(min=1.0)


def crater_loss(output: torch.Tensor, batch: dict[str, torch.Tensor],
                regression_weight: float = 1.0) -> tuple[torch.Tensor, dict[str, float]]:
    """Total loss of a forward pass ``output`` (N, 4, G, G) on a sampler ``batch``, and its parts."""
    heat = focal_heatmap_loss(output[:, :1], batch["heat"], batch["heat_weight"])
    reg = regression_loss(output[:, 1:], batch["regression"], batch["regression_weight"])
    return heat + regression_weight * reg, {"heat": heat.item(), "regression": reg.item()}
