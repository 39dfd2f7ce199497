"""A labelled training image: the unit the patch sampler draws from."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Source:
    """One single-band image with its true craters.

    image: (H, W) float32, radiance-like values (any affine scale; patches are normalised).
    craters: (k, 3) float32 ``col_px, row_px, diameter_px`` in the pixel-index frame of ``image``.
    kind: ``"nac"`` (real LRO NAC) or ``"sim"`` (synthetic rendering).
    ignored: (j, 3) circles that are neither positives nor negatives (e.g. faint synthetic craters).
    """

    name: str
    image: np.ndarray
    craters: np.ndarray
    kind: str
    ignored: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
