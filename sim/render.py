"""Nadir (orthographic) rendering of a height field: surface normals, cast shadows and reflectance.

Map frame: x east, y north, z up; height rasters have row 0 at the north edge. Sun azimuth is clockwise from
north towards the sun, incidence is the angle from the zenith (degrees).
"""
from __future__ import annotations

import cv2
import numpy as np

from sim.reflectance import HapkeParams, reflectance

_CHUNK_ROWS = 512
FILL_LIGHT = 0.08   # terrain-scattered light in shadows, fraction of level-ground I/F (matches NAC shadow levels)


def check_sun(sun_azimuth_deg: float, sun_incidence_deg: float) -> None:
    """Raise ValueError unless the sun is above the horizon (incidence in [0, 90)) and finite."""
    if not np.isfinite(sun_azimuth_deg):
        raise ValueError(f"sun_azimuth_deg must be finite, got {sun_azimuth_deg}")
    if not 0.0 <= sun_incidence_deg < 90.0:
        raise ValueError(f"sun_incidence_deg must be in [0, 90), got {sun_incidence_deg}")


def sun_vector(sun_azimuth_deg: float, sun_incidence_deg: float) -> np.ndarray:
    """Unit vector towards the sun in the map frame (x east, y north, z up)."""
    az, inc = np.radians(sun_azimuth_deg), np.radians(sun_incidence_deg)
    return np.array([np.sin(az) * np.sin(inc), np.cos(az) * np.sin(inc), np.cos(inc)])


def level_ground(model: str, sun_incidence_deg: float, params: HapkeParams | None = None) -> float:
    """I/F of level ground under this sun seen from the zenith (the scale of fill light and exposures)."""
    mu0 = float(np.cos(np.radians(sun_incidence_deg)))
    return float(reflectance(model, np.float32(mu0), np.float32(1.0), np.float32(mu0), params))


def surface_normals(height: np.ndarray, res_m: float) -> np.ndarray:
    """Unit normals (3, H, W) float32 in the map frame from central differences of ``height`` (m)."""
    gy, gx = np.gradient(height.astype(np.float32), np.float32(res_m))
    normals = np.stack([-gx, gy, np.ones_like(gx)])      # rows run south, so dz/dy_north = -d/drow
    normals /= np.sqrt((normals * normals).sum(axis=0, keepdims=True))
    return normals


def cast_shadows(height: np.ndarray, res_m: float, sun_azimuth_deg: float, sun_incidence_deg: float) -> np.ndarray:
    """Fraction of each pixel lit by the sun (float32, 0 = cast shadow, 1 = lit; edges anti-aliased).

    The raster is rotated so that the sun lies along +columns; a pixel is shadowed when some pixel towards
    the sun rises above the sun ray through it, found with one reverse running maximum per row.
    """
    check_sun(sun_azimuth_deg, sun_incidence_deg)
    if sun_incidence_deg < 1e-3:
        return np.ones(height.shape, np.float32)
    h, w = height.shape
    angle = sun_azimuth_deg - 90.0        # rotates the direction towards the sun onto +columns
    rot = cv2.getRotationMatrix2D((0.5 * (w - 1), 0.5 * (h - 1)), angle, 1.0)
    cos_a, sin_a = abs(rot[0, 0]), abs(rot[0, 1])
    out_w, out_h = int(np.ceil(w * cos_a + h * sin_a)), int(np.ceil(w * sin_a + h * cos_a))
    rot[0, 2] += 0.5 * (out_w - w)
    rot[1, 2] += 0.5 * (out_h - h)
    floor = float(height.min()) - 1e4
    rotated = cv2.warpAffine(height.astype(np.float32), rot, (out_w, out_h), flags=cv2.INTER_LINEAR,
                             borderMode=cv2.BORDER_CONSTANT, borderValue=floor)
    drop_per_px = np.float32(res_m / np.tan(np.radians(sun_incidence_deg)))
    g = rotated - drop_per_px * np.arange(out_w, dtype=np.float32)[None, :]
    horizon = np.maximum.accumulate(g[:, ::-1], axis=1)[:, ::-1]
    horizon[:, :-1] = horizon[:, 1:]
    horizon[:, -1] = floor
    lit = (g >= horizon - np.float32(1e-4)).astype(np.float32)
    back = cv2.warpAffine(lit, rot, (w, h), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                          borderMode=cv2.BORDER_REPLICATE)
    return np.clip(back, 0.0, 1.0)


def render_ortho(height: np.ndarray, res_m: float, sun_azimuth_deg: float, sun_incidence_deg: float,
                 model: str = "hapke", albedo: np.ndarray | None = None, shadows: bool = True,
                 params: HapkeParams | None = None, fill: float = FILL_LIGHT) -> np.ndarray:
    """Nadir-view radiance factor I/F (float32 (H, W), clipped to [0, 1]) of a height field (m, res ``res_m``).

    ``albedo`` multiplies the result (mean ~1); ``shadows`` adds cast shadows by marching towards the sun;
    ``model`` is "hapke", "lambert" or "lunar_lambert" (see sim.reflectance); ``fill`` adds light scattered by
    the surrounding terrain into shadows, as a fraction of the I/F of level ground (0 for pure direct light).
    """
    check_sun(sun_azimuth_deg, sun_incidence_deg)
    height = np.asarray(height)
    if height.ndim != 2 or min(height.shape) < 2:
        raise ValueError(f"height must be a 2-D array of at least 2x2, got shape {height.shape}")
    if albedo is not None and np.shape(albedo) != height.shape:
        raise ValueError(f"albedo shape {np.shape(albedo)} differs from height shape {height.shape}")
    sun = sun_vector(sun_azimuth_deg, sun_incidence_deg).astype(np.float32)
    out = np.empty(height.shape, np.float32)
    # chunks of rows, with one row of overlap for the central differences
    for r0 in range(0, height.shape[0], _CHUNK_ROWS):
        r1 = min(height.shape[0], r0 + _CHUNK_ROWS)
        a, b = max(0, r0 - 1), min(height.shape[0], r1 + 1)
        n = surface_normals(height[a:b], res_m)[:, r0 - a: r0 - a + (r1 - r0)]
        mu0 = np.tensordot(sun, n, axes=1)
        out[r0:r1] = reflectance(model, mu0, n[2], np.full_like(mu0, sun[2]), params)
    if shadows:
        out *= cast_shadows(height, res_m, sun_azimuth_deg, sun_incidence_deg)
    if fill > 0:
        out += np.float32(fill * level_ground(model, sun_incidence_deg, params))
    if albedo is not None:
        out *= albedo
    return np.clip(out, 0.0, 1.0)
