"""CPU inference graph of a trained :class:`CraterNet`: the same function, fewer and cheaper kernels.

Built once from the trained network by ``InferenceNet(net)`` (``net`` is not modified):
- batch norms folded into the 3x3 convolutions;
- the 1x1 lateral convolutions and the two 1x1 heads (merged into one 4-channel product) run as one matrix
  product over the channel axis of the channels_last tensor (PyTorch sends single-thread 1x1 convolutions to a
  slow im2col path with an extra bias copy);
- the decoder's "nearest 2x upsample, then add" is an in-place add into the lateral output of the coarse map
  with its columns doubled, broadcast over each pair of rows (whole rows are the inner loop: broadcasting single
  pixels over both axes took 3-7x longer on the Zen 5 in bfloat16, a third of the network's time);
- under bfloat16 autocast the heads are computed with float32 accuracy from the bfloat16 features
  (``Pointwise(compensated=True)``): a plain bfloat16 product rounds the heatmap logits by up to ~0.03, which the
  confidence calibration amplifies (NAC validation fused F1 0.797 against 0.800 in float32), while converting the
  24-channel features to float32 costs more than the whole head.
On this project's 2-core Xeon (AVX-512, no AMX) a detection pass costs 12-24 % less CPU time than with eager
``CraterNet`` in channels_last; outputs agree to float rounding (tests compare them).
"""
from __future__ import annotations

import copy

import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from catalog.detect.cnn.model import CraterNet


def _fold_batchnorm(module: nn.Module) -> None:
    """Fold every ``Conv2d`` -> ``BatchNorm2d`` pair of Sequential children into the convolution (in place)."""
    for child in module.children():
        if isinstance(child, nn.Sequential):
            for i in range(len(child) - 1):
                if isinstance(child[i], nn.Conv2d) and isinstance(child[i + 1], nn.BatchNorm2d):
                    child[i] = fuse_conv_bn_eval(child[i], child[i + 1])
                    child[i + 1] = nn.Identity()
        _fold_batchnorm(child)


class Pointwise(nn.Module):
    """A 1x1 convolution as ``x @ W^T + b`` over the channel axis; output channels_last, (N, C_out, H, W).

    ``compensated``: for a bfloat16 input, return float32 ``x @ W^T + b`` accurate to float32 rounding of the
    products instead of a bfloat16 result (see :meth:`_compensated`); float32 inputs are unaffected.
    """

    def __init__(self, weight: torch.Tensor, bias: torch.Tensor, compensated: bool = False) -> None:
        super().__init__()
        self.weight_t = nn.Parameter(weight.reshape(weight.shape[0], -1).t().contiguous(), requires_grad=False)
        self.bias = nn.Parameter(bias.clone(), requires_grad=False)
        self.compensated = compensated
        if compensated:  # the weights' bfloat16 high and low parts, split once (:meth:`_compensated`)
            high = self.weight_t.detach().to(torch.bfloat16)
            self.register_buffer("weight_high", high, persistent=False)
            self.register_buffer("weight_low", (self.weight_t.detach() - high.float()).to(torch.bfloat16),
                                 persistent=False)

    @classmethod
    def from_convs(cls, *convs: nn.Conv2d, compensated: bool = False) -> "Pointwise":
        """One product computing the 1x1 ``convs`` (same input) with their outputs stacked along channels."""
        weight = torch.cat([c.weight.detach() for c in convs])
        bias = torch.cat([c.bias.detach() if c.bias is not None else torch.zeros(c.out_channels) for c in convs])
        return cls(weight, bias, compensated)

    def _compensated(self, rows: torch.Tensor) -> torch.Tensor:
        """float32 ``rows @ W^T + b`` from bfloat16 ``rows`` (P, C_in) with bfloat16 products only: the weights
        split into a bfloat16 head and tail, and the rounding error of the main product recovered by a second
        product that subtracts it inside the float32 accumulator (oneDNN adds the bias term before rounding)."""
        high = torch.mm(rows, self.weight_high)
        error = torch.addmm(high, rows, self.weight_high, beta=-1.0)
        return high.float().add_(error).add_(torch.mm(rows, self.weight_low)).add_(self.bias)  # in float32

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, C_in, H, W) -> (N, C_out, H, W), computed on the NHWC view (a copy only if ``x`` is not NHWC)."""
        n, c, h, w = x.shape
        rows = x.permute(0, 2, 3, 1).reshape(-1, c)
        if self.compensated and rows.dtype == torch.bfloat16:
            out = self._compensated(rows)
        else:
            out = torch.addmm(self.bias, rows, self.weight_t)
        return out.view(n, h, w, -1).permute(0, 3, 1, 2)


def add_upsampled_(fine: torch.Tensor, coarse: torch.Tensor) -> torch.Tensor:
    """``fine += nearest_upsample(coarse)`` in place, where ``fine`` is channels_last (N, C, 2h, 2w), ``coarse``
    (N, C, h, w); returns ``fine``."""
    n, c, h2, w2 = fine.shape
    h, w = coarse.shape[-2:]
    if (h2, w2) != (2 * h, 2 * w):
        raise ValueError(f"add_upsampled_: fine map {h2}x{w2} is not twice the coarse {h}x{w}")
    wide = coarse.permute(0, 2, 3, 1).repeat_interleave(2, dim=2)  # (N, h, 2w, C): each column twice
    fine.permute(0, 2, 3, 1).view(n, h, 2, w2, c).add_(wide[:, :, None])  # both rows of each pair
    return fine


class InferenceNet(nn.Module):
    """The inference graph of one trained :class:`CraterNet` (see the module docstring); same input/output as
    ``net(x)``."""

    def __init__(self, net: CraterNet) -> None:
        super().__init__()
        net = copy.deepcopy(net).eval()
        _fold_batchnorm(net)
        self.stages = nn.ModuleList([net.enc1, net.enc2, net.enc3, net.enc4])
        self.lat = nn.ModuleList([Pointwise.from_convs(c) for c in net.lat])
        self.smooth = net.smooth
        self.head = Pointwise.from_convs(net.heatmap, net.regression, compensated=True)
        self.to(memory_format=torch.channels_last)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 1, H, W) normalised image, H and W multiples of 16 -> (N, 4, H/s, W/s), as ``CraterNet``."""
        x = x.contiguous(memory_format=torch.channels_last)
        feats = []
        for stage in self.stages:
            x = stage(x)
            feats.append(x)
        feats = feats[len(feats) - len(self.lat):]
        top = self.lat[-1](feats[-1])
        for i in range(len(feats) - 2, -1, -1):
            top = self.smooth[i](add_upsampled_(self.lat[i](feats[i]), top))
        return self.head(top)

