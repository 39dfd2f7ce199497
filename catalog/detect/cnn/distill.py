"""Self-distillation of the test-time augmentation: a single-pass student learns its teacher's TTA average.

The teacher is a trained :class:`CraterNet` whose output is averaged over symmetries of the input
(``tta.SYMMETRY_SETS``, as :class:`~catalog.detect.cnn.detector.CnnDetector` does at inference); the student
(same architecture, warm-started from the teacher) is trained on the same random patches to reproduce that
average in one pass (soft targets), beside the usual label loss. Then inference can drop the symmetries.
"""
from __future__ import annotations

import torch
from torch.nn import functional as F

from catalog.detect.cnn.inference_net import InferenceNet
from catalog.detect.cnn.model import CraterNet
from catalog.detect.cnn.tta import SYMMETRY_SETS


class TtaTeacher:
    """Frozen teacher: ``teacher(images)`` is the symmetry-averaged output (N, 4, G, G) of a (N, 1, P, P) batch
    (heat logit, log D, column and row offset, as ``CraterNet``); ``symmetries`` is a key of ``SYMMETRY_SETS``."""

    def __init__(self, net: CraterNet, symmetries: int = 8) -> None:
        if symmetries not in SYMMETRY_SETS:
            raise ValueError(f"symmetries: must be one of {sorted(SYMMETRY_SETS)}, got {symmetries}")
        self.net = InferenceNet(net.eval())
        self.symmetries = SYMMETRY_SETS[symmetries]

    @torch.inference_mode()
    def __call__(self, images: torch.Tensor) -> torch.Tensor:
        """Mean of the raw outputs over the symmetries (logits averaged, as at inference), float32."""
        total = torch.zeros(0)
        for k, sym in enumerate(self.symmetries):
            out = sym.undo(self.net(sym.apply(images)))
            total = out.contiguous() if k == 0 else total.add_(out)
        return (total / len(self.symmetries)).clone()


def distill_loss(output: torch.Tensor, teacher: torch.Tensor, peaks: torch.Tensor) -> tuple[torch.Tensor, dict]:
    """Soft-target loss of a student ``output`` (N, 4, G, G) against the ``teacher`` average (same shape).

    Heatmap: KL divergence of the per-cell Bernoulli (student sigmoid against teacher sigmoid), summed and divided
    by ``peaks`` (the label peak count, the normaliser of the focal loss, so both terms have the same scale).
    Regression (log D, offsets): L1 to the teacher's, weighted by the teacher's centre probability (where it sees
    a crater). Returns the sum and its parts (floats, for the log)."""
    target = torch.sigmoid(teacher[:, :1])
    logit = output[:, :1]
    entropy = F.binary_cross_entropy(target, target, reduction="sum")  # makes the heat term a KL >= 0
    heat = (F.binary_cross_entropy_with_logits(logit, target, reduction="sum") - entropy) / peaks.clamp(min=1.0)
    weight = target
    reg = (torch.abs(output[:, 1:] - teacher[:, 1:]) * weight).sum() / (3.0 * weight.sum()).clamp(min=1e-6)
    return heat + reg, {"distill_heat": heat.item(), "distill_regression": reg.item()}
