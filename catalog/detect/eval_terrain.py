"""Independent metre-scale terrain generator for held-out detector evaluation.

Deliberately separate from ``sim/`` (different crater shape, degradation and noise models) so
that the detectors are not evaluated on the generator they were tuned against. Terrain: a
fractal (power-law spectrum) background plus superposed craters with a parabolic bowl, a raised
rim and an inverse-cube ejecta apron; each crater is degraded by topographic diffusion, which
for a linear diffusion equation is exactly a Gaussian blur of the crater's own relief (older
craters get a longer diffusion length). Truth depths are measured on the degraded profile.

Pixel frame: row 0 = north, ``col`` east; the map frame has its origin at the tile centre.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import pandas as pd


@dataclass(frozen=True)
class EvalTerrainConfig:
    """Parameters of one evaluation tile.

    size_px: tile side, pixels (1024). res_m: metres per pixel (0.5).
    d_min_px / d_max_px: crater diameter range, pixels (6 / 160).
    craters_per_mpx: number of craters >= d_min_px per megapixel (400), cumulative SFD slope sfd_slope (-2).
    depth_ratio_fresh: fresh depth/diameter (0.2); rim_ratio: rim height / depth (0.2).
    max_diffusion: largest diffusion length as a fraction of the crater radius (0.45); degradation is uniform.
    roughness_m: RMS height of the fractal background (0.4 m), spectral exponent hurst_beta (3.2).
    noise_m: white DTM noise, metres (0.02).
    """

    size_px: int = 1024
    res_m: float = 0.5
    d_min_px: float = 6.0
    d_max_px: float = 160.0
    craters_per_mpx: float = 400.0
    sfd_slope: float = -2.0
    depth_ratio_fresh: float = 0.2
    rim_ratio: float = 0.2
    max_diffusion: float = 0.45
    roughness_m: float = 0.4
    hurst_beta: float = 3.2
    noise_m: float = 0.02


@dataclass(frozen=True)
class EvalTerrain:
    """A generated tile: ``height`` (H, W) float32 metres and the truth ``craters``.

    ``craters`` columns: col_px, row_px, diameter_px (pixel frame), x_m, y_m, diameter_m (map frame,
    origin at the tile centre); diameter and depth_m are the rim crest's after degradation, depth_ratio, degradation.
    """

    height: np.ndarray
    res_m: float
    craters: pd.DataFrame


def _fractal_background(shape: tuple[int, int], config: EvalTerrainConfig, rng: np.random.Generator) -> np.ndarray:
    """Gaussian random field with a power-law spectrum, scaled to ``roughness_m`` RMS."""
    ky = np.fft.fftfreq(shape[0])[:, None]
    kx = np.fft.rfftfreq(shape[1])[None, :]
    k = np.hypot(kx, ky)
    k[0, 0] = np.inf
    amplitude = k ** (-config.hurst_beta / 2.0)
    spectrum = amplitude * (rng.normal(size=k.shape) + 1j * rng.normal(size=k.shape))
    field = np.fft.irfft2(spectrum, s=shape)
    return (field * (config.roughness_m / field.std())).astype(np.float32)


def _sample_diameters(config: EvalTerrainConfig, rng: np.random.Generator) -> np.ndarray:
    """Diameters (px) from a truncated power-law cumulative size-frequency distribution."""
    n = rng.poisson(config.craters_per_mpx * config.size_px ** 2 / 1e6)
    a = config.sfd_slope
    u = rng.uniform(size=n)
    lo, hi = config.d_min_px ** a, config.d_max_px ** a
    return (lo + u * (hi - lo)) ** (1.0 / a)


def crater_relief(radius_px: float, depth: float, rim: float, diffusion_px: float) -> np.ndarray:
    """Square patch (odd side) of one diffused crater's relief, metres, centred on the crater.

    Parabolic bowl from the rim crest ``rim`` down to ``rim - depth`` at the centre, ``rim (R/r)^3``
    outside; then a Gaussian blur of standard deviation ``diffusion_px`` (topographic diffusion).
    """
    half = int(np.ceil(2.5 * radius_px + 3.0 * diffusion_px)) + 2
    axis = np.arange(-half, half + 1, dtype=np.float32)
    r = np.hypot(axis[None, :], axis[:, None]) / radius_px
    inside = rim - depth * (1.0 - r ** 2)
    outside = rim / np.maximum(r, 1.0) ** 3
    patch = np.where(r <= 1.0, inside, outside).astype(np.float32)
    patch -= outside[0, half]  # zero relief at the patch edge
    if diffusion_px > 0.3:
        patch = cv2.GaussianBlur(patch, (0, 0), diffusion_px, borderType=cv2.BORDER_REPLICATE)
    return patch


def _measured_rim(patch: np.ndarray, radius_px: float) -> tuple[float, float]:
    """Rim-crest diameter (px) and crest-to-floor depth of an isolated, degraded crater patch."""
    half = patch.shape[0] // 2
    profile = patch[half, half:].astype(float)  # radial profile (patches are rotationally symmetric)
    i = int(np.argmax(profile[: int(2.0 * radius_px) + 1]))
    offset = 0.0
    if 0 < i < profile.size - 1:  # parabolic sub-pixel crest
        left, mid, right = profile[i - 1:i + 2]
        denom = left - 2.0 * mid + right
        offset = 0.5 * (left - right) / denom if denom < 0 else 0.0
    return 2.0 * (i + offset), float(profile[i] - profile[0])


def make_eval_terrain(config: EvalTerrainConfig | None = None, seed: int = 0) -> EvalTerrain:
    """Generate one evaluation tile with ``seed`` (deterministic)."""
    config = config or EvalTerrainConfig()
    rng = np.random.default_rng(seed)
    n = config.size_px
    height = _fractal_background((n, n), config, rng)
    diameters = _sample_diameters(config, rng)
    rows = []
    for diameter in diameters:
        col, row = rng.uniform(0, n, size=2)
        radius = diameter / 2.0
        degradation = rng.uniform()
        depth = config.depth_ratio_fresh * diameter * config.res_m
        patch = crater_relief(radius, depth, config.rim_ratio * depth, degradation * config.max_diffusion * radius)
        half = patch.shape[0] // 2
        # integer placement: the centre is the centre of the pixel containing (col, row)
        ic, ir = int(col), int(row)
        r0, c0 = max(ir - half, 0), max(ic - half, 0)
        r1, c1 = min(ir + half + 1, n), min(ic + half + 1, n)
        height[r0:r1, c0:c1] += patch[r0 - ir + half:r1 - ir + half, c0 - ic + half:c1 - ic + half]
        crest_diameter, crest_depth = _measured_rim(patch, radius)
        rows.append({"col_px": float(ic), "row_px": float(ir), "diameter_px": crest_diameter,
                     "depth_m": crest_depth, "degradation": degradation})
    height += rng.normal(0.0, config.noise_m, size=height.shape).astype(np.float32)
    craters = pd.DataFrame(rows, columns=["col_px", "row_px", "diameter_px", "depth_m", "degradation"])
    craters["x_m"] = (craters["col_px"] + 0.5 - n / 2.0) * config.res_m
    craters["y_m"] = (n / 2.0 - craters["row_px"] - 0.5) * config.res_m
    craters["diameter_m"] = craters["diameter_px"] * config.res_m
    craters["depth_ratio"] = craters["depth_m"] / craters["diameter_m"]
    return EvalTerrain(height=height, res_m=config.res_m, craters=craters)


def _sun_vector(sun_azimuth_deg: float, sun_incidence_deg: float) -> np.ndarray:
    """Unit vector towards the sun in (east, north, up)."""
    az, inc = np.radians(sun_azimuth_deg), np.radians(sun_incidence_deg)
    return np.array([np.sin(inc) * np.sin(az), np.sin(inc) * np.cos(az), np.cos(inc)])


def cast_shadows(height: np.ndarray, res_m: float, sun_azimuth_deg: float, sun_incidence_deg: float) -> np.ndarray:
    """Boolean mask of pixels in cast shadow (the sun hidden by terrain towards it)."""
    h, w = height.shape
    # rotate so that the direction towards the sun points to +col (east, azimuth 90)
    rot = cv2.getRotationMatrix2D((w / 2.0, h / 2.0), 90.0 - sun_azimuth_deg, 1.0)
    side = int(np.ceil(np.hypot(h, w))) + 2
    rot[:, 2] += (side - np.array([w, h])) / 2.0
    valid = cv2.warpAffine(np.ones_like(height, np.uint8), rot, (side, side), flags=cv2.INTER_NEAREST)
    z = cv2.warpAffine(height.astype(np.float32), rot, (side, side), flags=cv2.INTER_LINEAR)
    z[valid == 0] = -np.inf
    drop = res_m * np.tan(np.radians(90.0 - sun_incidence_deg))  # ray rise per pixel towards the sun
    shadow = np.zeros_like(z, dtype=np.uint8)
    horizon = np.full(side, -np.inf, np.float32)
    for c in range(side - 1, -1, -1):
        horizon -= drop
        shadow[:, c] = z[:, c] < horizon
        np.maximum(horizon, z[:, c], out=horizon)
    back = cv2.warpAffine(shadow, rot, (w, h), flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)
    return back.astype(bool)


def render_shaded(height: np.ndarray, res_m: float, sun_azimuth_deg: float, sun_incidence_deg: float,
                  albedo: float = 0.6) -> np.ndarray:
    """Lambertian rendering with cast shadows, float32 radiance in [0, 1] (nadir view)."""
    gy, gx = np.gradient(height.astype(np.float32), res_m)
    # gradient along rows points south; the map y axis points north
    normal = np.stack([-gx, gy, np.ones_like(gx)])
    normal /= np.linalg.norm(normal, axis=0)
    cos_i = np.tensordot(_sun_vector(sun_azimuth_deg, sun_incidence_deg), normal, axes=1)
    radiance = albedo * np.clip(cos_i, 0.0, None)
    radiance[cast_shadows(height, res_m, sun_azimuth_deg, sun_incidence_deg)] = 0.0
    return np.clip(radiance, 0.0, 1.0).astype(np.float32)


def sensor_image(radiance: np.ndarray, noise: float = 0.01, seed: int = 0) -> np.ndarray:
    """Add Gaussian read noise (fraction of full scale) and quantise to uint8."""
    rng = np.random.default_rng(seed)
    noisy = radiance + rng.normal(0.0, noise, size=radiance.shape)
    return np.clip(np.round(noisy * 255.0), 0, 255).astype(np.uint8)
