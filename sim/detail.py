"""Procedural sub-DEM surface detail: tileable slope fields that extend the terrain's fractal spectrum.

Close-range and low-altitude views resolve the ground far below the DEM pixel. The renderers perturb the DEM
normals with the slopes of a periodic fBm patch sampled at world coordinates, band-limited to wavelengths
shorter than two DEM pixels so nothing resolved by the DEM is counted twice. Anchored to the ground, the
detail is identical in every view (stereo and multi-view matching stay valid).
"""
from __future__ import annotations

import functools
from dataclasses import dataclass

import cv2
import numpy as np
import scipy.fft

from sim.fractal import fbm_field
from sim.terrain import Terrain


@dataclass(frozen=True)
class DetailConfig:
    """Scales of the detail patches (metres)."""

    patch_px: int = 1024                 # side of each periodic patch
    patch_res_m: tuple[float, ...] = (0.04, 0.005)   # one patch per resolution, coarse to fine


class SurfaceDetail:
    """Slope perturbations (d z / d x_east, d z / d y_north) for any map point, below a DEM resolution.

    ``hurst`` and ``roughness_m`` (Allan deviation at a 1 m lag) are those of the terrain's fractal background,
    so the detail continues its spectrum below the DEM pixel ``dem_res_m``.
    """

    def __init__(self, dem_res_m: float, hurst: float, roughness_m: float, seed: int,
                 config: DetailConfig = DetailConfig()):
        rng = np.random.default_rng(seed)
        self.patches: list[tuple[float, np.ndarray]] = []   # (resolution, 2-channel slopes east / north)
        upper = 2.0 * dem_res_m
        for res in sorted(config.patch_res_m, reverse=True):
            if res >= dem_res_m:
                continue
            height = fbm_field((config.patch_px, config.patch_px), res, hurst,
                               config.patch_px * res, rng) * np.float32(roughness_m)
            sx, sy = _band_slopes(height, res, upper)
            self.patches.append((res, cv2.merge([sx, sy])))
            upper = 2.0 * res          # the next, finer patch starts at this one's Nyquist wavelength

    def slopes(self, x_m: np.ndarray, y_m: np.ndarray, pixel_m: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """Summed detail slopes at map points; patches finer than the local ``pixel_m`` footprint are faded out."""
        sx = np.zeros(np.shape(x_m), np.float32)
        sy = np.zeros(np.shape(x_m), np.float32)
        x, y = np.asarray(x_m), np.asarray(y_m)
        for res, slopes in self.patches:
            u = (x / res).astype(np.float32)
            v = (-y / res).astype(np.float32)
            weight = np.clip(2.0 - np.asarray(pixel_m, np.float32) / np.float32(4.0 * res), 0.0, 1.0)
            sampled = cv2.remap(slopes, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
            sx += weight * sampled[..., 0]
            sy += weight * sampled[..., 1]
        return sx, sy


def _band_slopes(height: np.ndarray, res_m: float, max_wavelength_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Spectral x (east) and y (north) slopes of a periodic patch, keeping wavelengths < ``max_wavelength_m``."""
    n_rows, n_cols = height.shape
    ky = scipy.fft.fftfreq(n_rows, d=res_m)[:, None]
    kx = scipy.fft.rfftfreq(n_cols, d=res_m)[None, :]
    k = np.sqrt(kx * kx + ky * ky)
    k_cut = 1.0 / max_wavelength_m
    keep = np.clip((k - k_cut) / k_cut, 0.0, 1.0)            # smooth high-pass ramp over one octave
    spectrum = scipy.fft.rfft2(height) * keep
    sx = scipy.fft.irfft2(spectrum * (2j * np.pi * kx), s=height.shape)
    sy = -scipy.fft.irfft2(spectrum * (2j * np.pi * ky), s=height.shape)   # rows run south
    return sx.astype(np.float32), sy.astype(np.float32)


@functools.lru_cache(maxsize=4)
def _cached(dem_res_m: float, hurst: float, roughness_m: float, seed: int) -> SurfaceDetail:
    return SurfaceDetail(dem_res_m, hurst, roughness_m, seed)


def terrain_detail(terrain: Terrain) -> SurfaceDetail:
    """The (cached) sub-DEM detail of a terrain: the same surface for every view of one site."""
    c = terrain.config
    return _cached(terrain.res_m, c.hurst, c.roughness_m, terrain.seed + 7919)
