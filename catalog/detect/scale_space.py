"""Multi-scale depression candidates on a height field: difference-of-Gaussians on a pyramid.

A bowl of diameter D gives a positive scale-normalised DoG peak at its centre at a scale
sigma ~ ``sigma_per_diameter`` * D. Each pyramid level covers one octave of sigma, so the cost
is about 4/3 of one full-resolution octave. Anisotropic pixels (equirectangular DEMs) are
handled by a per-row ``x_scale`` = pixel width / pixel height: the blur along rows uses
sigma / x_scale so that the kernels are circular on the ground.
"""
from __future__ import annotations

from collections.abc import Callable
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
    noise_sigmas: a peak must also exceed this many robust standard deviations (1.4826 MAD) of its
        DoG image, the scale's noise floor, so noisy DTMs do not turn into pits (3.0).
    noise_sample_step: the MAD is computed on every n-th pixel in each axis (4).
    scale_extrema_only: keep only peaks that are also maxima across scale (True); False keeps every
        spatial maximum of every scale, several diameter hypotheses per site for overlapping craters.
    """

    d_min_px: float = 8.0
    d_max_px: float = 300.0
    scales_per_octave: int = 3
    sigma_per_diameter: float = 0.22
    min_response: float = 0.006
    noise_sigmas: float = 3.0
    noise_sample_step: int = 4
    scale_extrema_only: bool = True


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


def _robust_sigma(values: np.ndarray) -> float:
    """1.4826 x the median absolute deviation: the standard deviation of the bulk, ignoring craters."""
    return 1.4826 * float(np.median(np.abs(values - np.median(values))))


def pyramid(height: np.ndarray, n_levels: int) -> list[np.ndarray]:
    """Gaussian pyramid (cv2.pyrDown), level 0 = ``height`` as float32."""
    levels = [np.ascontiguousarray(height, dtype=np.float32)]
    for _ in range(n_levels - 1):
        if min(levels[-1].shape) < 8:
            break
        levels.append(cv2.pyrDown(levels[-1]))
    return levels


def depression_candidates(height: np.ndarray, config: ScaleSpaceConfig = ScaleSpaceConfig(),
                          x_scale: np.ndarray | None = None, valid: np.ndarray | None = None,
                          threshold_scale: Callable[[float], float] | None = None) -> np.ndarray:
    """Local maxima of the DoG over space and scale: ``(k, 4)`` col, row, diameter (px), response.

    ``height`` is a finite float raster (NaNs filled by the caller), in height units per pixel
    (the response threshold is relative to the diameter expressed in pixels, so pass heights in
    pixel units, i.e. metres / resolution). ``valid`` masks pixels where candidates may lie.
    ``threshold_scale(diameter_px)`` multiplies ``min_response`` per scale (e.g. shallower large craters).
    """
    k = 2.0 ** (1.0 / config.scales_per_octave)
    # DoG j spans sigmas j and j + 1 (centre sigma0 k^(j + 1/2)); the first extremum scale (j = 1) is d_min
    sigma0 = config.sigma_per_diameter * config.d_min_px / k ** 1.5
    n_octaves = max(1, int(np.ceil(np.log2(config.d_max_px / config.d_min_px))))
    kernel = np.ones((3, 3), np.uint8)
    out = []
    xs = x_scale
    base = blur(np.ascontiguousarray(height, dtype=np.float32), sigma0, xs)
    for level in range(n_octaves):
        sigmas = sigma0 * k ** np.arange(config.scales_per_octave + 3)
        blurred = [base]
        for s_prev, s_next in zip(sigmas[:-1], sigmas[1:]):  # incremental blurs: smaller kernels
            blurred.append(blur(blurred[-1], float(np.sqrt(s_next ** 2 - s_prev ** 2)), xs))
        scale = 2.0 ** level
        prev, cur = blurred[1] - blurred[0], blurred[2] - blurred[1]
        for j in range(1, config.scales_per_octave + 1):
            nxt = blurred[j + 2] - blurred[j + 1]
            diameter_level = sigmas[j] * np.sqrt(k) / config.sigma_per_diameter  # DoG j: between sigmas j, j+1
            if diameter_level * scale > config.d_max_px * 1.2:
                break
            factor = 1.0 if threshold_scale is None else threshold_scale(diameter_level * scale)
            threshold = max(config.min_response * factor * diameter_level,
                            config.noise_sigmas * _robust_sigma(cur[::config.noise_sample_step,
                                                                    ::config.noise_sample_step]))
            peak = (cur >= threshold) & (cur >= cv2.dilate(cur, kernel))
            rows, cols = np.nonzero(peak)
            resp = cur[rows, cols]
            keep = np.ones(rows.size, bool)
            if config.scale_extrema_only:
                keep &= (resp > prev[rows, cols]) & (resp >= nxt[rows, cols])
            if valid is not None:
                keep &= valid[np.minimum(rows * 2 ** level, valid.shape[0] - 1),
                              np.minimum(cols * 2 ** level, valid.shape[1] - 1)]
            rows, cols, resp = rows[keep], cols[keep], resp[keep]
            out.append(np.column_stack([cols * scale, rows * scale, np.full(rows.size, diameter_level * scale),
                                        resp / diameter_level]))
            prev, cur = cur, nxt
        # next octave (SIFT-style): the image blurred to 2 sigma0, every second pixel, is at sigma0 there
        base = np.ascontiguousarray(blurred[config.scales_per_octave][::2, ::2])
        xs = None if xs is None else xs[::2]
        if min(base.shape) < 8:
            break
    return np.concatenate(out) if out else np.zeros((0, 4))
