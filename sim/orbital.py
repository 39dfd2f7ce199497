"""LRO NAC stand-in: sensor model and orbital products (ortho-images and a coarse DTM) of a terrain."""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from affine import Affine
from rasterio.transform import from_origin

from sim.render import render_ortho
from sim.terrain import Terrain


@dataclass(frozen=True)
class SensorNoise:
    """Detector noise: shot noise from the photo-electron count plus Gaussian read noise."""

    full_well_e: float = 8000.0   # electrons at full scale (sets the shot-noise SNR, ~90 at full scale)
    read_noise_e: float = 40.0    # read noise, electrons RMS

    def __post_init__(self) -> None:
        if self.full_well_e <= 0 or self.read_noise_e < 0:
            raise ValueError("SensorNoise: full_well_e must be > 0 and read_noise_e >= 0")


def exposure_for(radiance: np.ndarray, percentile: float = 99.7, headroom: float = 1.05) -> float:
    """I/F mapped to full scale so that the given percentile of ``radiance`` lands just below saturation."""
    return max(float(np.percentile(radiance, percentile)) * headroom, 1e-6)


def nac_image(radiance: np.ndarray, seed: int, psf_sigma_px: float = 0.5, noise: SensorNoise = SensorNoise(),
              bits: int = 8, exposure: float | None = None) -> np.ndarray:
    """Sensor model: Gaussian PSF (sigma in output pixels), shot + read noise, quantisation to ``bits``.

    ``radiance`` is I/F at the output pixel size; ``exposure`` is the I/F that maps to full scale (default
    chosen from the image, like the stretched NAC products). Returns uint8 (bits <= 8) or uint16.
    """
    if radiance.ndim != 2:
        raise ValueError(f"radiance must be 2-D, got shape {radiance.shape}")
    if not 1 <= bits <= 16:
        raise ValueError(f"bits must be in [1, 16], got {bits}")
    if psf_sigma_px < 0:
        raise ValueError(f"psf_sigma_px must be >= 0, got {psf_sigma_px}")
    rng = np.random.default_rng(seed)
    image = radiance.astype(np.float32)
    if psf_sigma_px > 0:
        image = cv2.GaussianBlur(image, (0, 0), psf_sigma_px, borderType=cv2.BORDER_REFLECT)
    scale = exposure if exposure is not None else exposure_for(image)
    electrons = np.clip(image / np.float32(scale), 0.0, None) * np.float32(noise.full_well_e)
    sigma = np.sqrt(electrons + np.float32(noise.read_noise_e ** 2))
    electrons += sigma * rng.standard_normal(electrons.shape, dtype=np.float32)
    full = 2 ** bits - 1
    dn = np.rint(np.clip(electrons / np.float32(noise.full_well_e), 0.0, 1.0) * full)
    return dn.astype(np.uint8 if bits <= 8 else np.uint16)


def product_grid(terrain: Terrain, res_m: float) -> tuple[tuple[int, int], Affine]:
    """Shape and transform of a product covering the terrain at ~``res_m`` (adjusted to tile it exactly)."""
    if res_m < terrain.res_m:
        raise ValueError(f"res_m={res_m} is finer than the terrain ({terrain.res_m} m/px)")
    h, w = terrain.height.shape
    n_cols, n_rows = max(1, int(round(w * terrain.res_m / res_m))), max(1, int(round(h * terrain.res_m / res_m)))
    res_x = w * terrain.res_m / n_cols
    return (n_rows, n_cols), from_origin(terrain.x_west_m, terrain.y_north_m, res_x, res_x)


def orbital_image(terrain: Terrain, res_m: float, sun_azimuth_deg: float, sun_incidence_deg: float, seed: int,
                  radiance: np.ndarray | None = None, **sensor) -> tuple[np.ndarray, Affine]:
    """NAC-like nadir image of ``terrain`` at ``res_m`` m/px: (uint8/uint16 image, transform).

    ``radiance`` (I/F at the terrain resolution, from render_ortho) may be passed to reuse one rendering
    across products; ``sensor`` goes to nac_image (psf_sigma_px, noise, bits, exposure).
    """
    if radiance is None:
        radiance = render_ortho(terrain.height, terrain.res_m, sun_azimuth_deg, sun_incidence_deg,
                                albedo=terrain.albedo)
    (n_rows, n_cols), transform = product_grid(terrain, res_m)
    coarse = cv2.resize(radiance, (n_cols, n_rows), interpolation=cv2.INTER_AREA)
    return nac_image(coarse, seed, **sensor), transform


def orbital_dtm(terrain: Terrain, res_m: float = 2.0, seed: int = 0, smoothing_px: float = 1.2,
                noise_m: float = 0.3, noise_corr_px: float = 2.0) -> tuple[np.ndarray, Affine]:
    """Coarse NAC-DTM-like height model: area-averaged to ``res_m``, smoothed, with correlated noise (m).

    Returns (float32 heights in metres, transform). ``noise_m`` is the RMS of the added noise.
    """
    if noise_m < 0 or smoothing_px < 0 or noise_corr_px < 0:
        raise ValueError("orbital_dtm: noise_m, smoothing_px and noise_corr_px must be >= 0")
    (n_rows, n_cols), transform = product_grid(terrain, res_m)
    dtm = cv2.resize(terrain.height, (n_cols, n_rows), interpolation=cv2.INTER_AREA)
    if smoothing_px > 0:
        dtm = cv2.GaussianBlur(dtm, (0, 0), smoothing_px, borderType=cv2.BORDER_REFLECT)
    if noise_m > 0:
        rng = np.random.default_rng(seed)
        noise = rng.standard_normal(dtm.shape, dtype=np.float32)
        if noise_corr_px > 0:
            noise = cv2.GaussianBlur(noise, (0, 0), noise_corr_px, borderType=cv2.BORDER_REFLECT)
        dtm = dtm + noise * np.float32(noise_m / max(float(noise.std()), 1e-12))
    return dtm.astype(np.float32), transform
