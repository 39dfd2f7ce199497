"""Crater measurements: depth from a DTM (rim-to-floor) or from shadow length, and their sigmas.

Pixel units throughout (diameters and depths in pixel heights); callers multiply by the ground
resolution. Angles in degrees.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from catalog.detect.rim import RimConfig, fit_rims
from catalog.detect.shadow_length import ShadowLengthConfig

#: shadows longer than this fraction of the diameter may be truncated by the far wall
_MAX_SHADOW_FRACTION = 0.95


@dataclass(frozen=True)
class MeasureConfig:
    """Measurement parameters.

    rim: rim fit used for DTM depths.
    min_valid_fraction: rays with a rim needed to trust a DTM depth (0.3).
    shadow_length_sigma_px: uncertainty of a measured shadow length, pixels (1.0).
    estimated_incidence_sigma_deg: incidence uncertainty when it was estimated from the image (10).
    shadow_length: measurement of shadow lengths in the image for craters no shadow detector measured.
    """

    rim: RimConfig = field(default_factory=lambda: RimConfig(iterations=1, r_inner=0.75, r_outer=1.3))
    min_valid_fraction: float = 0.3
    shadow_length_sigma_px: float = 1.0
    estimated_incidence_sigma_deg: float = 10.0
    shadow_length: ShadowLengthConfig = field(default_factory=ShadowLengthConfig)


@dataclass(frozen=True)
class Depths:
    """Per-crater depth and its 1-sigma, pixel units; NaN where not measurable."""

    depth_px: np.ndarray
    sigma_px: np.ndarray


def dtm_depths(height_px: np.ndarray | list[np.ndarray], circles: np.ndarray, config: MeasureConfig = MeasureConfig(),
               x_scale: np.ndarray | None = None) -> Depths:
    """Rim-crest-to-floor depths at fixed circles ``(k, 3: col, row, diameter)`` on a DTM in pixel units.

    The rim is searched around the given diameter (``config.rim`` window); sigma combines the rim
    height scatter (:attr:`RimFit.sigma_depth`) with a 5 % shape term.
    """
    circles = np.asarray(circles, float).reshape(-1, 3)
    if circles.shape[0] == 0:
        return Depths(np.zeros(0), np.zeros(0))
    fit = fit_rims(height_px, circles, config.rim, x_scale=x_scale)
    usable = (fit.valid_fraction >= config.min_valid_fraction) & np.isfinite(fit.depth) & (fit.depth > 0)
    depth = np.where(usable, fit.depth, np.nan)
    return Depths(depth_px=depth, sigma_px=np.where(usable, np.hypot(fit.sigma_depth, 0.05 * fit.depth), np.nan))


def shadow_depths(diameter_px: np.ndarray, shadow_length_px: np.ndarray, sun_incidence_deg: float,
                  incidence_known: bool = True, config: MeasureConfig = MeasureConfig()) -> Depths:
    """Depths of paraboloidal bowls from the shadow length along the sun direction.

    A ray from the sun-side rim crest at elevation ``e = 90 - incidence`` meets the paraboloid
    ``z = d ((r / R)^2 - 1)`` after ``L``; solving gives ``d = tan(e) D^2 / (4 (D - L))``. Shadows
    reaching the far wall (L >= 0.95 D) give a lower bound, reported with a 50 % sigma.
    Sigma propagates the shadow length and the incidence uncertainty.
    """
    diameter = np.asarray(diameter_px, float)
    length = np.asarray(shadow_length_px, float)
    tan_e = np.tan(np.radians(90.0 - sun_incidence_deg))
    clipped = np.minimum(length, _MAX_SHADOW_FRACTION * diameter)
    with np.errstate(invalid="ignore", divide="ignore"):
        depth = tan_e * diameter ** 2 / (4.0 * (diameter - clipped))
        d_length = depth / (diameter - clipped) * config.shadow_length_sigma_px
        sigma_inc = 0.0 if incidence_known else config.estimated_incidence_sigma_deg
        elevation = np.radians(90.0 - sun_incidence_deg)
        d_angle = depth / (np.sin(elevation) * np.cos(elevation)) * np.radians(sigma_inc)  # d tan(e) / tan(e)
        sigma = np.hypot(d_length, d_angle)
    truncated = length >= _MAX_SHADOW_FRACTION * diameter
    sigma = np.where(truncated, np.maximum(sigma, 0.5 * depth), sigma)
    measurable = np.isfinite(length) & (length > 0)
    return Depths(depth_px=np.where(measurable, depth, np.nan), sigma_px=np.where(measurable, sigma, np.nan))
