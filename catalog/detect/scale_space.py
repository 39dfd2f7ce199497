"""Multi-scale depression candidates on a height field: difference-of-Gaussians on a pyramid.

A bowl of diameter D gives a positive scale-normalised DoG peak at its centre at a scale
sigma ~ ``sigma_per_diameter`` * D. Each pyramid level covers one octave of sigma, so the cost
is about 4/3 of one full-resolution octave. Anisotropic pixels (equirectangular DEMs) are
handled by a per-row ``x_scale`` = pixel width / pixel height: the blur along rows uses
sigma / x_scale so that the kernels are circular on the ground.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class ScaleSpaceConfig:
    """Scale-space search parameters.

    d_min_px / d_max_px: crater diameters searched, pixels along a column (8 / 300).
    scales_per_octave: DoG scales per octave (3).
    sigma_per_diameter: DoG scale of the peak response per crater diameter (0.22).
    min_response: smallest DoG peak kept, as a fraction of the diameter in height units (0.006).
    """

    d_min_px: float = 8.0
    d_max_px: float = 300.0
    scales_per_octave: int = 3
    sigma_per_diameter: float = 0.22
    min_response: float = 0.006


def blur(image: np.ndarray, sigma: float, x_scale: np.ndarray | None = None) -> np.ndarray:
    """Gaussian blur with ``sigma`` pixels along columns and ``sigma / x_scale[row]`` along rows."""
    if x_scale is None:
        return cv2.GaussianBlur(image, (0, 0), sigma, borderType=cv2.BORDER_REFLECT)
    out = cv2.GaussianBlur(image, (1, 2 * int(np.ceil(3 * sigma)) + 1), 0, sigmaY=sigma,
                           borderType=cv2.BORDER_REFLECT)
    sigma_x = sigma / x_scale
    # rows with sigma_x within 2% of each other share one horizontal pass
    keys = np.round(np.log(sigma_x) / np.log(1.02)).astype(int)
    for key in np.unique(keys):
        rows = np.flatnonzero(keys == key)
        s = float(1.02 ** key)
        ksize = 2 * int(np.ceil(3 * s)) + 1
        out[rows] = cv2.GaussianBlur(np.ascontiguousarray(out[rows]), (ksize, 1), s, sigmaY=1e-6,
                                     borderType=cv2.BORDER_REFLECT)
    return out


def _level_x_scale(x_scale: np.ndarray | None, n_rows: int, level: int) -> np.ndarray | None:
    if x_scale is None:
        return None
    centres = np.arange(n_rows) * 2.0 ** level  # pyrDown keeps pixel 2i of the finer level
    return np.interp(centres, np.arange(x_scale.size), x_scale)


def pyramid(height: np.ndarray, n_levels: int) -> list[np.ndarray]:
    """Gaussian pyramid (cv2.pyrDown), level 0 = ``height`` as float32."""
    levels = [np.ascontiguousarray(height, dtype=np.float32)]
    for _ in range(n_levels - 1):
        if min(levels[-1].shape) < 8:
            break
        levels.append(cv2.pyrDown(levels[-1]))
    return levels


def depression_candidates(height: np.ndarray, config: ScaleSpaceConfig = ScaleSpaceConfig(),
                          x_scale: np.ndarray | None = None, valid: np.ndarray | None = None) -> np.ndarray:
    """Local maxima of the DoG over space and scale: ``(k, 4)`` col, row, diameter (px), response.

    ``height`` is a finite float raster (NaNs filled by the caller), in height units per pixel
    (the response threshold is relative to the diameter expressed in pixels, so pass heights in
    pixel units, i.e. metres / resolution). ``valid`` masks pixels where candidates may lie.
    """
    k = 2.0 ** (1.0 / config.scales_per_octave)
    # DoG j spans sigmas j and j + 1 (centre sigma0 k^(j + 1/2)); the first extremum scale (j = 1) is d_min
    sigma0 = config.sigma_per_diameter * config.d_min_px / k ** 1.5
    n_octaves = max(1, int(np.ceil(np.log2(config.d_max_px / config.d_min_px))))
    levels = pyramid(height, n_octaves)
    kernel = np.ones((3, 3), np.uint8)
    out = []
    for level, image in enumerate(levels):
        xs = _level_x_scale(x_scale, image.shape[0], level)
        sigmas = sigma0 * k ** np.arange(config.scales_per_octave + 3)
        blurred = [blur(image, sigmas[0], xs)]
        for s_prev, s_next in zip(sigmas[:-1], sigmas[1:]):  # incremental blurs: smaller kernels
            blurred.append(blur(blurred[-1], float(np.sqrt(s_next ** 2 - s_prev ** 2)), xs))
        scale = 2.0 ** level
        prev, cur = blurred[1] - blurred[0], blurred[2] - blurred[1]
        for j in range(1, config.scales_per_octave + 1):
            nxt = blurred[j + 2] - blurred[j + 1]
            diameter_level = sigmas[j] * np.sqrt(k) / config.sigma_per_diameter  # DoG j: between sigmas j, j+1
            if diameter_level * scale > config.d_max_px * 1.2:
                break
            peak = (cur >= config.min_response * diameter_level) & (cur >= cv2.dilate(cur, kernel))
            rows, cols = np.nonzero(peak)
            resp = cur[rows, cols]
            keep = (resp > prev[rows, cols]) & (resp >= nxt[rows, cols])
            if valid is not None:
                keep &= valid[np.minimum(rows * 2 ** level, valid.shape[0] - 1),
                              np.minimum(cols * 2 ** level, valid.shape[1] - 1)]
            rows, cols, resp = rows[keep], cols[keep], resp[keep]
            out.append(np.column_stack([cols * scale, rows * scale, np.full(rows.size, diameter_level * scale),
                                        resp / diameter_level]))
            prev, cur = cur, nxt
    return np.concatenate(out) if out else np.zeros((0, 4))
