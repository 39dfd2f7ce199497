"""Image shading to relative topography: sun azimuth estimation and a linear shape-from-shading.

For a Lambert-like surface lit at incidence ``i`` from the unit direction ``s`` (towards the
sun), relative radiance is ``I / I0 - 1 ~ -tan(i) * dz/ds``: each crater shows a dark inner wall
on the sun side (it faces away from the sun) and a bright wall opposite, the shadow/highlight
pair. Integrating along ``s`` (a regularised inverse in the Fourier domain) turns that pair
back into a bowl, a pseudo-height in pixel units on which the DEM detector runs unchanged.

Pixel frame: row 0 = north, columns east; sun azimuth clockwise from north (towards the sun).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import scipy.fft
from scipy.stats import skew

#: incidence used where one is needed before it can be estimated, degrees
DEFAULT_INCIDENCE_DEG = 70.0


@dataclass(frozen=True)
class ShadingConfig:
    """Shape-from-shading parameters.

    cross_damping: regularisation of the integration across the sun direction, fraction of |k|^2 (0.05).
    longest_px: wavelengths above this many pixels are suppressed (1200).
    azimuth_band_px: wavelength band (pixels) used to estimate the sun azimuth (4, 64).
    shadow_level: relative radiance below which a pixel is shadow (-0.6).
    slope_prior: robust spread of relative radiance / tan(incidence) on cratered terrain (0.055),
        i.e. the typical slope along the sun; calibrated on eval_terrain tuning renders (seeds 0-9).
    incidence_range_deg: estimated incidences are clipped to this range (15, 87).
    background_px: scale of the local brightness background that radiance is relative to (64 px).
    """

    cross_damping: float = 0.05
    longest_px: float = 1200.0
    azimuth_band_px: tuple[float, float] = (4.0, 64.0)
    shadow_level: float = -0.6
    slope_prior: float = 0.055
    incidence_range_deg: tuple[float, float] = (15.0, 87.0)
    background_px: float = 64.0


def sun_direction_px(sun_azimuth_deg: float) -> np.ndarray:
    """Unit vector towards the sun in (col, row) pixel axes (row grows southwards)."""
    az = np.radians(sun_azimuth_deg)
    return np.array([np.sin(az), -np.cos(az)])


def relative_radiance(image: np.ndarray, source: str = "image", background_px: float | None = None) -> np.ndarray:
    """``image / background - 1`` as float32; raises ``ValueError`` naming ``source`` for blank images.

    The background is the image median, or with ``background_px`` a Gaussian-smoothed image of that
    scale (pixels), which removes albedo and regional-slope brightness variations.
    """
    image = np.asarray(image, dtype=np.float32)
    finite = np.isfinite(image)
    if image.ndim != 2 or not finite.any():
        raise ValueError(f"{source}: expected a 2-D image with finite pixels, got shape {image.shape}")
    level = float(np.median(image[finite]))
    if level <= 0 or float(np.ptp(image[finite])) == 0.0:
        raise ValueError(f"{source}: image is blank (median {level}, no contrast)")
    filled = np.where(finite, image, level).astype(np.float32)
    background = np.float32(level)
    if background_px is not None:
        background = np.maximum(_smooth_background(filled, background_px), np.float32(0.05 * level))
    return np.where(finite, filled / background - 1.0, 0.0).astype(np.float32)


def _smooth_background(image: np.ndarray, sigma_px: float) -> np.ndarray:
    """Gaussian smoothing at a large ``sigma_px``, done on an image shrunk so that sigma is 4 pixels."""
    factor = max(1, int(sigma_px // 4))
    small = cv2.resize(image, (max(1, image.shape[1] // factor), max(1, image.shape[0] // factor)),
                       interpolation=cv2.INTER_AREA)
    small = cv2.GaussianBlur(small, (0, 0), sigma_px / factor, borderType=cv2.BORDER_REFLECT)
    return cv2.resize(small, image.shape[::-1], interpolation=cv2.INTER_LINEAR)


def _frequencies(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Angular frequencies (rad / px) of an rfft2 grid: along columns (x) and rows (y)."""
    ky = 2.0 * np.pi * scipy.fft.fftfreq(shape[0])[:, None]
    kx = 2.0 * np.pi * scipy.fft.rfftfreq(shape[1])[None, :]
    return kx, ky


def estimate_sun_azimuth(image: np.ndarray, config: ShadingConfig = ShadingConfig()) -> float:
    """Sun azimuth (degrees, clockwise from north, towards the sun) estimated from the image alone.

    The shading axis is the principal direction of the band-passed power spectrum (radiance
    responds to slopes along the sun direction only); the 180-degree ambiguity is resolved by
    integrating both ways: craters are pits, so the right sense gives negatively skewed relief.
    """
    rel = relative_radiance(image, background_px=config.background_px)
    spectrum = scipy.fft.rfft2(rel, workers=-1)
    kx, ky = _frequencies(rel.shape)
    k = np.hypot(kx, ky)
    lo, hi = 2.0 * np.pi / config.azimuth_band_px[1], 2.0 * np.pi / config.azimuth_band_px[0]
    w = np.where((k >= lo) & (k <= hi), np.abs(spectrum) ** 2 / np.maximum(k, 1e-12) ** 2, 0.0)
    moment = np.array([[np.sum(w * kx * kx), np.sum(w * kx * ky)], [np.sum(w * kx * ky), np.sum(w * ky * ky)]])
    axis = np.linalg.eigh(moment)[1][:, -1]  # (col, row) direction of strongest shading
    azimuth = float(np.degrees(np.arctan2(axis[0], -axis[1]))) % 360.0
    scores = []
    for candidate in (azimuth, (azimuth + 180.0) % 360.0):
        relief = pseudo_height(rel, candidate, DEFAULT_INCIDENCE_DEG, config, spectrum=spectrum)
        band = cv2.GaussianBlur(relief, (0, 0), 1.5) - cv2.GaussianBlur(relief, (0, 0), 6.0)
        scores.append(skew(band, axis=None))
    return azimuth if scores[0] <= scores[1] else (azimuth + 180.0) % 360.0


def estimate_sun_incidence(rel: np.ndarray, config: ShadingConfig = ShadingConfig()) -> float:
    """Sun incidence (degrees from the zenith) from the spread of lit relative radiance ``rel``.

    Radiance contrast grows as tan(incidence) times the slopes along the sun; with the typical
    slope ``slope_prior`` this inverts to an incidence (a prior, not a measurement: +-10 deg).
    """
    lit = rel[rel > config.shadow_level]
    if lit.size == 0:
        return config.incidence_range_deg[1]
    spread = 1.4826 * float(np.median(np.abs(lit - np.median(lit))))
    incidence = float(np.degrees(np.arctan(spread / config.slope_prior)))
    return float(np.clip(incidence, *config.incidence_range_deg))


def pseudo_height(rel: np.ndarray, sun_azimuth_deg: float, sun_incidence_deg: float,
                  config: ShadingConfig = ShadingConfig(), spectrum: np.ndarray | None = None) -> np.ndarray:
    """Relative topography (pixel units) from relative radiance ``rel`` by regularised integration.

    Solves ``rel = -tan(incidence) * dz/ds`` in the least-squares sense with damping of the
    ill-posed cross-sun direction and of wavelengths beyond ``longest_px``.
    """
    if not 0.0 < sun_incidence_deg < 90.0:
        raise ValueError(f"sun_incidence_deg: expected a value in (0, 90), got {sun_incidence_deg}")
    if spectrum is None:
        spectrum = scipy.fft.rfft2(rel, workers=-1)
    kx, ky = _frequencies(rel.shape)
    s = sun_direction_px(sun_azimuth_deg)
    ks = kx * s[0] + ky * s[1]
    k2 = kx ** 2 + ky ** 2
    floor = (2.0 * np.pi / config.longest_px) ** 2
    # z_hat = rel_hat / (-tan(i) * 1j * ks), regularised as a damped least-squares inverse
    gain = (ks / (np.tan(np.radians(sun_incidence_deg)) * (ks ** 2 + config.cross_damping * k2 + floor)))
    spectrum = spectrum * (1j * gain.astype(np.float32))  # complex64 keeps the inverse FFT single precision
    return scipy.fft.irfft2(spectrum, s=rel.shape, workers=-1).astype(np.float32)
