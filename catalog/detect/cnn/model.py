"""The compact fully-convolutional crater network (CenterNet-style heatmap + log-diameter).

One small encoder-decoder sees a single-band image at one pyramid level and predicts, on a grid at
``ModelConfig.stride`` input pixels, (0) the logit of "a crater centre is here", (1) the natural log
of the crater diameter in input pixels and (2, 3) the sub-cell offset ``d_col, d_row`` (grid cells)
from the cell to the crater centre. The same weights run on every level of an image pyramid, so
the network only has to know craters of ``ModelConfig.d_min_px``..``d_max_px`` pixels.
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
    decoder_width: channels of the top-down path back to stride 2 (24).
    stride: output grid step in input pixels (2; fixed by the architecture).
    d_min_px, d_max_px: crater diameters (input pixels of one level) the network is trained to
        report (6, 56); larger craters are left to coarser pyramid levels.
    """

    widths: tuple[int, int, int, int] = (16, 24, 48, 64)
    decoder_width: int = 24
    stride: int = 2
    d_min_px: float = 6.0
    d_max_px: float = 56.0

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
    """Encoder (strides 2-16) with a feature-pyramid decoder back to stride 2 and two 1x1 heads.

    Input (N, 1, H, W) normalised float32 with H, W multiples of 16; output (N, 4, H/2, W/2):
    centre-heatmap logit, log(diameter in input pixels), column offset and row offset (cells).
    """

    def __init__(self, config: ModelConfig | None = None) -> None:
        super().__init__()
        self.config = config or ModelConfig()
        w1, w2, w3, w4 = self.config.widths
        wd = self.config.decoder_width
        self.enc1 = nn.Sequential(_conv(1, w1, 2), _conv(w1, w1))
        self.enc2 = nn.Sequential(_conv(w1, w2, 2), _conv(w2, w2))
        self.enc3 = nn.Sequential(_conv(w2, w3, 2), _conv(w3, w3))
        self.enc4 = nn.Sequential(_conv(w3, w4, 2), _conv(w4, w4), _conv(w4, w4))
        self.lat = nn.ModuleList([nn.Conv2d(w, wd, 1) for w in (w1, w2, w3, w4)])
        self.smooth = nn.ModuleList([_conv(wd, wd) for _ in range(3)])
        self.heatmap = nn.Conv2d(wd, 1, 1)
        self.regression = nn.Conv2d(wd, 3, 1)
        nn.init.constant_(self.heatmap.bias, -4.0)  # rare positives: start near p = 0.02
        with torch.no_grad():
            self.regression.bias.copy_(torch.tensor([2.5, 0.0, 0.0]))  # log(12 px)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Heatmap logit, log-diameter and centre offset at stride 2 (see the class docstring)."""
        f1 = self.enc1(x)
        f2 = self.enc2(f1)
        f3 = self.enc3(f2)
        f4 = self.enc4(f3)
        top = self.lat[3](f4)
        for feat, lat, smooth in zip((f3, f2, f1), (self.lat[2], self.lat[1], self.lat[0]),
                                     (self.smooth[2], self.smooth[1], self.smooth[0])):
            top = smooth(lat(feat) + F.interpolate(top, size=feat.shape[-2:], mode="nearest"))
        return torch.cat([self.heatmap(top), self.regression(top)], dim=1)
