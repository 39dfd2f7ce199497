"""Depression segmentation: multi-scale blobs of below-ground points become crater candidates.

The ground-relative heights (and free-space samples) are binned on a grid; at each scale the mean depression
(negative part of the height) in a Gaussian window, computed by normalised convolution so that unobserved cells
do not count, is compared with a fraction of that of a window twice as wide (a damped difference of Gaussians).
Local maxima of this contrast above a threshold are candidates; across scales the strongest wins.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from onboard.detect.smoothing import gaussian_smooth


@dataclass(frozen=True)
class DepressionConfig:
    """Parameters of the depression segmentation (metres).

    cell_m: grid cell of the blob maps.
    scales_m: Gaussian window sigmas searched; a blob found at scale s starts the fit with radius radius_per_scale * s.
    min_contrast_m: minimum mean depression in a window, less surround_weight x that of its twice-wider surround
        (the local ground model already removes the regional trend, and sparse lidar rings give a poor surround).
    min_support: minimum Gaussian-weighted number of points in the window.
    max_candidates: at most this many candidates are returned, the strongest first.
    rank_radius_power: candidates are ranked by contrast x (start radius / 1 m)^rank_radius_power; above 0 this
        normalises for scale, so the wide, moderately deep blob of a 5-10 m crater is not crowded out of the
        ``max_candidates`` by the pits of 1-3 m craters and roughness, whose small-window contrast is higher.
    """

    cell_m: float = 0.5
    scales_m: tuple[float, ...] = (0.75, 1.25, 2.0, 3.5, 6.0)
    radius_per_scale: float = 1.6
    min_contrast_m: float = 0.08
    surround_weight: float = 0.5
    min_support: float = 6.0
    max_candidates: int = 12
    rank_radius_power: float = 0.0


@dataclass(frozen=True)
class Candidate:
    """A depression blob: centre (m, rover frame), starting rim radius (m), contrast (m) and the unit vector from
    the sensor towards the centre (rover frame)."""

    cx: float
    cy: float
    radius: float
    contrast: float
    view_dir: tuple[float, float]


def find_depressions(x: np.ndarray, y: np.ndarray, dz: np.ndarray,
                     config: DepressionConfig = DepressionConfig(),
                     sensor_xy: tuple[float, float] = (0.0, 0.0)) -> list[Candidate]:
    """Crater candidates from ground-relative heights ``dz`` (m) at rover-frame ``x, y`` (m) (points and
    free-space samples alike: both say the terrain is at most that high).

    ``sensor_xy`` is the sensor position in the rover frame (m); candidates are strongest first.
    """
    if len(x) == 0:
        return []
    c = config.cell_m
    pad = 2.0 * max(config.scales_m)
    x0, y0 = x.min() - pad, y.min() - pad
    ii = np.floor((x - x0) / c).astype(int)
    jj = np.floor((y - y0) / c).astype(int)
    shape = (ii.max() + 1 + int(pad / c), jj.max() + 1 + int(pad / c))
    flat = ii * shape[1] + jj
    maps = np.stack([np.bincount(flat, minlength=shape[0] * shape[1]),                       # points per cell
                     np.bincount(flat, np.minimum(dz, 0.0), shape[0] * shape[1])], -1)    # summed depression
    maps = maps.reshape(shape + (2,)).astype(np.float32)     # float32 maps: twice as fast to smooth
    found: list[Candidate] = []
    for s in config.scales_m:
        sig = s / c
        w_in, d_in = np.moveaxis(gaussian_smooth(maps, sig), -1, 0)
        support = w_in * 2.0 * np.pi * sig ** 2
        contrast = -d_in / np.maximum(w_in, 1e-9)
        if config.surround_weight > 0:
            w_out, d_out = np.moveaxis(gaussian_smooth(maps, 2.0 * sig), -1, 0)
            contrast += config.surround_weight * d_out / np.maximum(w_out, 1e-9)
        contrast[support < config.min_support] = 0.0
        peak = (contrast == ndimage.maximum_filter(contrast, size=3)) & (contrast >= config.min_contrast_m)
        for i, j in zip(*np.nonzero(peak)):
            cx, cy = x0 + (i + 0.5) * c, y0 + (j + 0.5) * c
            d = np.array([cx - sensor_xy[0], cy - sensor_xy[1]])
            dn = d / max(float(np.linalg.norm(d)), 1e-9)
            found.append(Candidate(cx=float(cx), cy=float(cy), radius=config.radius_per_scale * s,
                                   contrast=float(contrast[i, j]), view_dir=(float(dn[0]), float(dn[1]))))
    found.sort(key=lambda k: -k.contrast * k.radius ** config.rank_radius_power)
    kept: list[Candidate] = []
    for k in found:
        if all(np.hypot(k.cx - q.cx, k.cy - q.cy) > 0.7 * max(k.radius, q.radius) for q in kept):
            kept.append(k)
        if len(kept) == config.max_candidates:
            break
    return kept
