"""Fractal (fBm) random fields by spectral synthesis, used for background roughness and albedo."""
from __future__ import annotations

import numpy as np
import scipy.fft


def fbm_field(shape: tuple[int, int], res_m: float, hurst: float, corner_m: float,
              rng: np.random.Generator) -> np.ndarray:
    """Periodic zero-mean fBm field of unit Allan deviation at a 1 m lag.

    ``res_m`` is the pixel size (m); the power spectrum follows k^-(2*hurst + 2) for wavelengths shorter than
    ``corner_m`` and is flat above it (so relief does not grow without bound over large sites).
    Returns float32 (H, W); the field tiles seamlessly (useful for procedural detail).
    """
    h, w = shape
    ky = scipy.fft.fftfreq(h, d=res_m).astype(np.float32)[:, None]
    kx = scipy.fft.rfftfreq(w, d=res_m).astype(np.float32)[None, :]
    k = np.sqrt(kx * kx + ky * ky)
    k_corner = np.float32(1.0 / corner_m)
    amplitude = (np.maximum(k, k_corner) / k_corner) ** np.float32(-(hurst + 1.0))
    amplitude[0, 0] = 0.0
    noise = rng.standard_normal((h, w), dtype=np.float32)
    spectrum = scipy.fft.rfft2(noise, workers=2)
    spectrum *= amplitude
    field = scipy.fft.irfft2(spectrum, s=(h, w), workers=2).astype(np.float32)
    return field / allan_deviation(field, res_m, lag_m=1.0, hurst=hurst)


def allan_deviation(field: np.ndarray, res_m: float, lag_m: float, hurst: float) -> float:
    """RMS height difference (units of ``field``) at a horizontal lag of ``lag_m`` metres along rows.

    Lags shorter than a pixel are extrapolated from one pixel with the fractal scaling lag^hurst.
    """
    lag_px = max(1, int(round(lag_m / res_m)))
    diff = field[:, lag_px:] - field[:, :-lag_px]
    measured = float(np.sqrt(np.mean(diff.astype(np.float64) ** 2)))
    return measured * (lag_m / (lag_px * res_m)) ** hurst
