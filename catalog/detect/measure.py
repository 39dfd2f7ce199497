"""Crater measurements: depth from a DTM or from shadow length, their sigmas, and their combination.

DTM depths are model-based where the DTM's resolution limits them (:mod:`catalog.detect.depth_fit`: a crater
profile blurred by the DTM's point-spread function, fitted by least squares) and plain rim-to-floor readings where
the crater is well resolved, or where the model fit fails (the fallback; ``Depths.source`` says which was used).
Shadow depths invert the dark run along the sun line for a paraboloid: a cast shadow from the sun-side crest, or,
for short runs at moderate incidence, a lit sun-side wall too dim to tell from shadow.

Pixel units throughout (diameters and depths in pixel heights); callers multiply by the ground
resolution. Angles in degrees.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from catalog.detect.depth_fit import DepthFitConfig, fit_depths
from catalog.detect.rim import RimConfig, fit_rims
from catalog.detect.shadow_length import ShadowLengthConfig

LOG = logging.getLogger(__name__)

#: shadows longer than this fraction of the diameter may be truncated by the far wall
_MAX_SHADOW_FRACTION = 0.95
#: samples of the wall tilt (0 to grazing) over which the Lommel-Seeliger brightness ratio is inverted
_TILT_SAMPLES = 2001
#: central-difference steps of the shadow-depth sigma propagation: run length (pixels), incidence (degrees)
_LENGTH_STEP_PX, _INCIDENCE_STEP_DEG = 0.05, 0.1


@dataclass(frozen=True)
class MeasureConfig:
    """Measurement parameters.

    rim: rim fit used for rim-to-floor DTM depths.
    min_valid_fraction: rays with a rim needed to trust a rim-to-floor depth (0.3).
    depth_fit: the model-based DTM depth fit (PSF, search grids, sigma calibration).
    resolved_psf_fraction: craters whose radius exceeds the DTM's PSF sigma / this (0.12, i.e. R > 8 sigma) are
        resolved and keep the direct rim-to-floor reading (on sim tuning seeds its bias there is < 3 %; a sharp-rimmed
        bowl right at the threshold reads ~9 % low).
    fallback_sigma_fraction: the rim-to-floor fallback of an unresolved crater (no usable model fit) reads low
        (-30 % on sim tuning seeds 10-15); its sigma is at least this fraction of its depth (3.0: a reading used
        only where there is no other, nearly ignored beside a shadow depth; combined median error 0.173 with
        1.0, 0.170 with 3.0).
    shadow_length_sigma_px: uncertainty of a measured shadow length, pixels (1.0).
    estimated_incidence_sigma_deg: incidence uncertainty when it was estimated from the image (10).
    shadow_model_sigma_fraction: relative error of the paraboloid shadow model, added in quadrature (0.18: real
        and simulated bowls are not exact paraboloids; on sim tuning seeds 10-15, with ``shadow_dimmed_walls``,
        0.18 puts 67 % / 92 % of the shadow-depth errors within 1 / 2 sigma).
    shadow_dimmed_walls: the measured dark run also covers lit sun-side wall that is dimmer than
        ``shadow_length.dark_fraction`` of level ground (Lommel-Seeliger photometry, nadir view), so a short run
        can be a dim wall rather than a cast shadow; depths take the shallower of the two readings (True; False =
        cast shadow only, the plain paraboloid formula).
    shadow_length: measurement of shadow lengths in the image for craters no shadow detector measured.
    """

    rim: RimConfig = field(default_factory=lambda: RimConfig(iterations=1, r_inner=0.75, r_outer=1.3))
    min_valid_fraction: float = 0.3
    depth_fit: DepthFitConfig = field(default_factory=DepthFitConfig)
    resolved_psf_fraction: float = 0.12
    fallback_sigma_fraction: float = 3.0
    shadow_length_sigma_px: float = 1.0
    estimated_incidence_sigma_deg: float = 10.0
    shadow_model_sigma_fraction: float = 0.18
    shadow_dimmed_walls: bool = True
    shadow_length: ShadowLengthConfig = field(default_factory=ShadowLengthConfig)


#: values of :attr:`Depths.source`
SOURCES = ("", "rim", "model", "shadow", "combined")


@dataclass(frozen=True)
class Depths:
    """Per-crater depth and its 1-sigma, pixel units; NaN where not measurable.

    source: per crater, how the depth was measured (one of :data:`SOURCES`: "rim" = DTM rim-to-floor, "model" =
    DTM profile fit, "shadow", "combined" = inverse-variance mean of DTM and shadow, "" = none); None if unset.
    """

    depth_px: np.ndarray
    sigma_px: np.ndarray
    source: np.ndarray | None = None


def rim_to_floor_depths(height_px: np.ndarray | list[np.ndarray], circles: np.ndarray,
                        config: MeasureConfig = MeasureConfig(), x_scale: np.ndarray | None = None) -> Depths:
    """Plain rim-crest-to-floor depths at fixed circles ``(k, 3: col, row, diameter)`` on a DTM in pixel units.

    The rim is searched around the given diameter (``config.rim`` window); sigma combines the rim
    height scatter (:attr:`RimFit.sigma_depth`) with a 5 % shape term. No correction for the DTM's resolution.
    """
    circles = np.asarray(circles, float).reshape(-1, 3)
    if circles.shape[0] == 0:
        return Depths(np.zeros(0), np.zeros(0), np.zeros(0, object))
    fit = fit_rims(height_px, circles, config.rim, x_scale=x_scale)
    usable = (fit.valid_fraction >= config.min_valid_fraction) & np.isfinite(fit.depth) & (fit.depth > 0)
    depth = np.where(usable, fit.depth, np.nan)
    return Depths(depth_px=depth, sigma_px=np.where(usable, np.hypot(fit.sigma_depth, 0.05 * fit.depth), np.nan),
                  source=np.where(usable, "rim", "").astype(object))


def dtm_depths(height_px: np.ndarray | list[np.ndarray], circles: np.ndarray, config: MeasureConfig = MeasureConfig(),
               x_scale: np.ndarray | None = None) -> Depths:
    """Crest-to-floor depths of craters ``circles`` (k, 3: col, row, diameter; pixels) on a DTM in pixel units,
    corrected for the DTM's resolution.

    ``height_px`` is the DTM (NaN = no data) or its pyramid (:func:`scale_space.pyramid`). Craters resolved by the
    DTM (radius > PSF sigma / ``config.resolved_psf_fraction``) get the rim-to-floor reading, the others the
    profile fit of :func:`depth_fit.fit_depths`; either falls back to the other where it fails.
    """
    circles = np.asarray(circles, float).reshape(-1, 3)
    if circles.shape[0] == 0:
        return Depths(np.zeros(0), np.zeros(0), np.zeros(0, object))
    base = height_px[0] if isinstance(height_px, list) else height_px
    model = fit_depths(base, circles, config.depth_fit, x_scale=x_scale)
    rim = rim_to_floor_depths(height_px, circles, config, x_scale=x_scale)
    resolved = model.psf_sigma_px <= config.resolved_psf_fraction * circles[:, 2] / 2.0
    use_model = model.ok & ~(resolved & np.isfinite(rim.depth_px))
    depth = np.where(use_model, model.depth, rim.depth_px)
    fallback = ~resolved & ~model.ok & np.isfinite(rim.depth_px)
    rim_sigma = np.where(fallback, np.maximum(rim.sigma_px, config.fallback_sigma_fraction * rim.depth_px),
                         rim.sigma_px)
    sigma = np.where(use_model, model.sigma_depth, rim_sigma)
    source = np.where(use_model, "model", rim.source).astype(object)
    if fallback.any():
        LOG.info("DTM depths: model fit failed for %d of %d unresolved craters; rim-to-floor used (biased low)",
                 int(fallback.sum()), int((~resolved).sum()))
    return Depths(depth_px=depth, sigma_px=sigma, source=source)


def dim_wall_tilt_deg(sun_incidence_deg: float, dark_fraction: float) -> float:
    """Tilt away from the sun (degrees) at which a wall, seen from nadir, is ``dark_fraction`` as bright as level
    ground under Lommel-Seeliger photometry (radiance ~ mu0 / (mu0 + mu)); steeper walls read as shadow."""
    incidence = np.radians(sun_incidence_deg)
    tilt = np.linspace(0.0, 0.5 * np.pi - incidence, _TILT_SAMPLES)
    mu0, mu = np.cos(incidence + tilt), np.cos(tilt)
    ratio = (mu0 / (mu0 + mu)) / (np.cos(incidence) / (np.cos(incidence) + 1.0))
    return float(np.degrees(np.interp(dark_fraction, ratio[::-1], tilt[::-1])))


def _paraboloid_shadow_depth(diameter: np.ndarray, length: np.ndarray, sun_incidence_deg: float,
                             dim_tilt_deg: float | None) -> np.ndarray:
    """Depth of a paraboloid whose dark run along the sun line is ``length`` (same units as ``diameter``).

    Cast shadow from the sun-side crest: ``d = tan(e) D^2 / (4 (D - L))``. With ``dim_tilt_deg`` (walls tilted
    more than that read dark too, see :func:`dim_wall_tilt_deg`): the dark run also spans the sun-side wall down
    to where its slope ``4 d x / D^2`` falls to ``tan(dim)``, ``L = D / 2 - tan(dim) D^2 / (8 d)``; the run is the
    longer of the two, so the depth is the smaller of their inverses.
    """
    with np.errstate(invalid="ignore", divide="ignore"):
        depth = np.tan(np.radians(90.0 - sun_incidence_deg)) * diameter ** 2 / (4.0 * (diameter - length))
        if dim_tilt_deg is not None:
            near_half = diameter - 2.0 * length
            dim = np.tan(np.radians(dim_tilt_deg)) * diameter ** 2 / (4.0 * np.where(near_half > 0, near_half, np.nan))
            depth = np.where(near_half > 0, np.fmin(depth, dim), depth)
    return depth


def shadow_depths(diameter_px: np.ndarray, shadow_length_px: np.ndarray, sun_incidence_deg: float,
                  incidence_known: bool = True, config: MeasureConfig = MeasureConfig()) -> Depths:
    """Depths of paraboloidal bowls from the length of the dark run along the sun direction (pixels).

    A ray from the sun-side rim crest at elevation ``e = 90 - incidence`` meets the paraboloid
    ``z = d ((r / R)^2 - 1)`` after ``L``; solving gives ``d = tan(e) D^2 / (4 (D - L))``. With
    ``config.shadow_dimmed_walls`` a run may instead end where the lit sun-side wall becomes bright enough
    (:func:`_paraboloid_shadow_depth`). Shadows reaching the far wall (L >= 0.95 D) give a lower bound, reported
    with a 50 % sigma. Sigma propagates the shadow length and the incidence uncertainty (numerically) and adds
    the model error (``config.shadow_model_sigma_fraction`` of the depth).
    """
    diameter = np.asarray(diameter_px, float)
    length = np.asarray(shadow_length_px, float)
    clipped = np.minimum(length, _MAX_SHADOW_FRACTION * diameter)
    sigma_inc = 0.0 if incidence_known else config.estimated_incidence_sigma_deg
    dark = config.shadow_length.dark_fraction

    def depth_at(run: np.ndarray, incidence: float) -> np.ndarray:
        tilt = dim_wall_tilt_deg(incidence, dark) if config.shadow_dimmed_walls else None
        return _paraboloid_shadow_depth(diameter, run, incidence, tilt)

    depth = depth_at(clipped, sun_incidence_deg)
    dl, di = _LENGTH_STEP_PX, _INCIDENCE_STEP_DEG
    with np.errstate(invalid="ignore"):
        d_length = (depth_at(clipped + dl, sun_incidence_deg) - depth_at(clipped - dl, sun_incidence_deg)) \
            / (2.0 * dl) * config.shadow_length_sigma_px
        d_angle = (depth_at(clipped, sun_incidence_deg + di) - depth_at(clipped, sun_incidence_deg - di)) \
            / (2.0 * di) * sigma_inc if sigma_inc else 0.0
        sigma = np.sqrt(d_length ** 2 + d_angle ** 2 + (config.shadow_model_sigma_fraction * depth) ** 2)
    truncated = length >= _MAX_SHADOW_FRACTION * diameter
    sigma = np.where(truncated, np.maximum(sigma, 0.5 * depth), sigma)
    measurable = np.isfinite(length) & (length > 0) & np.isfinite(depth)
    return Depths(depth_px=np.where(measurable, depth, np.nan), sigma_px=np.where(measurable, sigma, np.nan),
                  source=np.where(measurable, "shadow", "").astype(object))


def combine_depths(dtm: Depths, shadow: Depths) -> Depths:
    """Inverse-variance weighted mean of DTM and shadow depths where both exist (their errors are independent:
    heights against image brightness), else whichever exists. Pixel units; sources become "combined"."""
    d1, s1, d2, s2 = dtm.depth_px, dtm.sigma_px, shadow.depth_px, shadow.sigma_px
    both = np.isfinite(d1) & np.isfinite(s1) & np.isfinite(d2) & np.isfinite(s2) & (s1 > 0) & (s2 > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        w1, w2 = 1.0 / s1 ** 2, 1.0 / s2 ** 2
        mean, sigma = (w1 * d1 + w2 * d2) / (w1 + w2), 1.0 / np.sqrt(w1 + w2)
    only_shadow = ~np.isfinite(d1) & np.isfinite(d2)
    depth = np.where(both, mean, np.where(only_shadow, d2, d1))
    out_sigma = np.where(both, sigma, np.where(only_shadow, s2, s1))
    sources = [np.full(len(d1), "", object) if x.source is None else x.source for x in (dtm, shadow)]
    source = np.where(both, "combined", np.where(only_shadow, sources[1], sources[0])).astype(object)
    return Depths(depth_px=depth, sigma_px=out_sigma, source=source)
