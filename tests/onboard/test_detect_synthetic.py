"""Analytic lidar scans for the detector tests (and tests of the generator itself).

Terrain: flat ground plus simple craters (bowl with a small flat floor, raised rim, r^-3 ejecta; deliberately not
the detector's own paraboloid) and optional hemispherical boulders, ray-marched along HDL-32E-like beams.
"""
from __future__ import annotations

import numpy as np

SENSOR_HEIGHT_M = 1.8     # LidarDetectorConfig().sensor_height_m (checked in test_detect_lidar)
ELEVATIONS_DEG = np.linspace(-30.67, 10.67, 32)


def terrain_height(x: np.ndarray, y: np.ndarray, craters=(), boulders=()) -> np.ndarray:
    """Height (m) at rover-frame points of craters (cx, cy, D, depth) and boulders (bx, by, radius)."""
    z = np.zeros(np.shape(x))
    for cx, cy, diameter, depth in craters:
        r = np.hypot(x - cx, y - cy) / (0.5 * diameter)
        rim = 0.2 * depth
        wall = np.clip((r - 0.2) / 0.8, 0.0, 1.0) ** 1.8
        z += np.where(r < 1.0, rim - depth + depth * wall, rim * np.maximum(r, 1.0) ** -3)
    for bx, by, radius in boulders:
        z += np.sqrt(np.clip(radius ** 2 - (x - bx) ** 2 - (y - by) ** 2, 0.0, None))
    return z


def lidar_scan(craters=(), boulders=(), az_step_deg: float = 0.5, max_range_m: float = 45.0,
               noise_m: float = 0.02, seed: int = 0) -> np.ndarray:
    """(N, 3) rover-frame returns of a levelled HDL-32E-like lidar at the detector's default mount height."""
    rng = np.random.default_rng(seed)
    el, az = np.meshgrid(np.deg2rad(ELEVATIONS_DEG[ELEVATIONS_DEG < 0]),
                         np.deg2rad(np.arange(0.0, 360.0, az_step_deg)), indexing="ij")
    d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1).reshape(-1, 3)
    t = np.arange(0.5, max_range_m, 0.08)
    hit = np.full(len(d), np.nan)
    for s in range(0, len(d), 1500):
        p = d[s:s + 1500, None, :] * t[None, :, None]
        below = p[..., 2] + SENSOR_HEIGHT_M < terrain_height(p[..., 0], p[..., 1], craters, boulders)
        ok = below.any(axis=1)
        hit[s:s + 1500][ok] = t[np.argmax(below, axis=1)[ok]]
    ok = np.isfinite(hit)
    pts = d[ok] * (hit[ok] + rng.normal(0.0, noise_m, ok.sum()))[:, None]
    pts[:, 2] += SENSOR_HEIGHT_M
    return pts


def test_flat_scan_rings_at_expected_ranges():
    pts = lidar_scan(noise_m=0.0, max_range_m=20.0)
    assert np.abs(pts[:, 2]).max() < 0.1
    ranges = np.unique(np.round(np.hypot(pts[:, 0], pts[:, 1]), 1))
    expected = SENSOR_HEIGHT_M / np.tan(np.deg2rad(30.67))
    assert abs(ranges.min() - expected) < 0.15


def test_crater_lowers_terrain_inside_and_raises_rim():
    z = terrain_height(np.array([10.0, 14.0, 20.0]), np.zeros(3), craters=[(10.0, 0.0, 8.0, 1.6)])
    assert z[0] < -1.0 and z[1] > 0.2 and 0 < z[2] < z[1]
