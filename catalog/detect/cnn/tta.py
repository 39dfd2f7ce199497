"""Test-time augmentation: symmetries of the square applied to the network input and undone on its output.

The network was trained with random flips and quarter turns, so all eight symmetries of the pixel grid are
in distribution; averaging the output over several of them is a cheap ensemble.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch


@dataclass(frozen=True)
class Symmetry:
    """Transpose rows and columns (optional), then flip the tensor dims ``flip`` (-1 columns, -2 rows)."""

    transpose: bool = False
    flip: tuple[int, ...] = ()

    def apply(self, x: torch.Tensor) -> torch.Tensor:
        """The transformed image, (..., H, W) -> (..., H, W) or (..., W, H)."""
        if self.transpose:
            x = x.transpose(-1, -2)
        return x.flip(self.flip) if self.flip else x

    def undo(self, out: torch.Tensor) -> torch.Tensor:
        """Network output (..., 4, G, G': heat logit, log D, column offset, row offset; one map or a batch) of
        the transformed image mapped back to the frame of the original image (a new tensor unless this is the
        identity)."""
        if self.flip:
            out = out.flip(self.flip)
            if -1 in self.flip:
                out[..., 2, :, :].neg_()  # a column flip reverses the column offset
            if -2 in self.flip:
                out[..., 3, :, :].neg_()
        if self.transpose:
            out = out.transpose(-1, -2)[..., [0, 1, 3, 2], :, :]  # transposed columns are rows
        return out


_FLIPS = (Symmetry(), Symmetry(flip=(-1,)), Symmetry(flip=(-2,)), Symmetry(flip=(-2, -1)))

#: averaged symmetry sets by size: 1 identity; 2 identity and the 180-degree rotation; 4 the flips of rows
#: and/or columns; 8 all symmetries of the square (the flips, with and without a transpose)
SYMMETRY_SETS: dict[int, tuple[Symmetry, ...]] = {
    1: (Symmetry(),),
    2: (Symmetry(), Symmetry(flip=(-2, -1))),
    4: _FLIPS,
    8: _FLIPS + tuple(Symmetry(True, s.flip) for s in _FLIPS),
}
