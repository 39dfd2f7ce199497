"""Image normalisation and resampling shared by training and inference (so both see the same input)."""
from __future__ import annotations

import cv2
import numpy as np

CLIP_SIGMA = 6.0  # normalised values are clipped to +-CLIP_SIGMA robust standard deviations
_MAX_STAT_SAMPLES = 1 << 18


def normalize(image: np.ndarray) -> np.ndarray:
    """Robust standardisation to float32: ``(x - median) / (IQR / 1.349)``, clipped, NaN -> 0.

    Statistics use at most ~262k evenly strided pixels, so the cost stays small on large images.
    A constant image maps to zeros.
    """
    x = np.asarray(image, dtype=np.float32)
    step = max(1, int(np.sqrt(x.size / _MAX_STAT_SAMPLES)))
    sample = x[::step, ::step]
    sample = sample[np.isfinite(sample)]
    if sample.size == 0:
        return np.zeros_like(x)
    q25, median, q75 = np.percentile(sample, (25.0, 50.0, 75.0))
    scale = (q75 - q25) / 1.349
    if not scale > 0:
        scale = float(sample.std()) or 1.0
    out = (x - np.float32(median)) / np.float32(scale)
    np.clip(out, -CLIP_SIGMA, CLIP_SIGMA, out=out)
    out[~np.isfinite(out)] = 0.0
    return out


def downsample(image: np.ndarray, factor: int) -> np.ndarray:
    """Box-average ``image`` by an integer ``factor`` (H and W must be multiples of it)."""
    if factor == 1:
        return image
    h, w = image.shape
    return cv2.resize(image, (w // factor, h // factor), interpolation=cv2.INTER_AREA)


def level_to_input_px(coord: np.ndarray, factor: float) -> np.ndarray:
    """Pixel-index coordinate on a level downsampled by ``factor`` -> coordinate in the input image."""
    return (np.asarray(coord) + 0.5) * factor - 0.5


def input_to_level_px(coord: np.ndarray, factor: float) -> np.ndarray:
    """Inverse of :func:`level_to_input_px`."""
    return (np.asarray(coord) + 0.5) / factor - 0.5
