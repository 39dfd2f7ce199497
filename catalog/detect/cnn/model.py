"""The compact fully-convolutional crater network (CenterNet-style heatmap + log-diameter).

One small encoder-decoder sees a single-band image at one pyramid level and predicts, on a grid at
``ModelConfig.stride`` input pixels, (0) the logit of "a crater centre is here", (1) the natural log
of the crater diameter in input pixels and (2, 3) the sub-cell offset ``d_col, d_row`` (grid cells)
from the cell to the crater centre. The same weights run on every level of an image pyramid, so
the network only has to know craters of ``ModelConfig.d_min_px``..``d_max_px`` pixels.

Label styles (``catalog.detect.label_styles``): the human NAC labels skip faint craters that the synthetic sites'
visible-truth rule counts. Each style has a network of this architecture of its own
(``catalog.detect.train.train_visible_style``).
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn
from torch.nn import functional as F


@dataclass(frozen=True)
class ModelConfig:
    """Architecture of :class:`CraterNet`.

    widths: channels at strides 2, 4, 8, 16 of the encoder (16, 24, 48, 64).
    decoder_width: channels of the top-down path back to the output stride (24).
    stride: output grid step in input pixels, 2 or 4 (2). With 4, the stride-2 stage is a single
        strided convolution and the decoder stops at stride 4 (about half the multiply-adds per pixel
        of stride 2); the offset head keeps centres sub-pixel.
    d_min_px, d_max_px: crater diameters (input pixels of one level) the network is trained to
        report (6, 56); larger craters are left to coarser pyramid levels.
    """

    widths: tuple[int, int, int, int] = (16, 24, 48, 64)
    decoder_width: int = 24
    stride: int = 2
    d_min_px: float = 6.0
    d_max_px: float = 56.0

    def __post_init__(self) -> None:
        if self.stride not in (2, 4):
            raise ValueError(f"stride: must be 2 or 4, got {self.stride}")

    def to_dict(self) -> dict:
        """JSON-ready dictionary (tuples as lists)."""
        out = asdict(self)
        out["widths"] = list(self.widths)
        return out

    @classmethod
    def from_dict(cls, data: dict) -> "ModelConfig":
        """Inverse of :meth:`to_dict`."""
        return cls(**{**data, "widths": tuple(data["widths"])})


def _conv(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    """3x3 convolution, batch norm, ReLU."""
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False),
                         nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


class CraterNet(nn.Module):
    """Encoder (strides 2-16) with a feature-pyramid decoder back to ``config.stride`` and 1x1 heads (heatmap,
    regression).

    Input (N, 1, H, W) normalised float32 with H, W multiples of 16; output (N, 4, H/s, W/s) with
    s = ``config.stride``: centre-heatmap logit, log(diameter in input pixels), column offset and row offset
    (cells).
    """

    def __init__(self, config: ModelConfig | None = None) -> None:
        super().__init__()
        self.config = config or ModelConfig()
        w1, w2, w3, w4 = self.config.widths
        wd = self.config.decoder_width
        self.enc1 = nn.Sequential(_conv(1, w1, 2), *([_conv(w1, w1)] if self.config.stride == 2 else []))
        self.enc2 = nn.Sequential(_conv(w1, w2, 2), _conv(w2, w2))
        self.enc3 = nn.Sequential(_conv(w2, w3, 2), _conv(w3, w3))
        self.enc4 = nn.Sequential(_conv(w3, w4, 2), _conv(w4, w4), _conv(w4, w4))
        decoded = (w1, w2, w3, w4)[self.config.stride // 2 - 1:]  # encoder stages from the output stride up
        self.lat = nn.ModuleList([nn.Conv2d(w, wd, 1) for w in decoded])
        self.smooth = nn.ModuleList([_conv(wd, wd) for _ in decoded[:-1]])
        self.heatmap = nn.Conv2d(wd, 1, 1)
        self.regression = nn.Conv2d(wd, 3, 1)
        nn.init.constant_(self.heatmap.bias, -4.0)  # rare positives: start near p = 0.02
        with torch.no_grad():
            self.regression.bias.copy_(torch.tensor([2.5, 0.0, 0.0]))  # log(12 px)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Heatmap logit, log-diameter and centre offset at the output stride (see the class docstring)."""
        feats = []
        for stage in (self.enc1, self.enc2, self.enc3, self.enc4):
            x = stage(x)
            feats.append(x)
        feats = feats[len(feats) - len(self.lat):]
        top = self.lat[-1](feats[-1])
        for i in range(len(feats) - 2, -1, -1):
            up = F.interpolate(top, size=feats[i].shape[-2:], mode="nearest")
            top = self.smooth[i](self.lat[i](feats[i]) + up)
        return torch.cat([self.heatmap(top), self.regression(top)], dim=1)
