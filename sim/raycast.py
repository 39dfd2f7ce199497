"""Ray casting against a height field along vertical half-planes (exact occlusion, fully vectorised).

A set of horizontal directions ("columns") from one sensor position is sampled at increasing horizontal
distances; every ray of a column (a fan of elevation angles, as in a lidar or a level camera column) hits the
terrain at the first sample whose elevation tangent, seen from the sensor, reaches the ray's tangent.
"""
from __future__ import annotations

import cv2
import numpy as np

from sim.terrain import Terrain

_OUTSIDE = -1e6        # height used beyond the terrain edge (never hit)
_TAN_CLIP = 1e3        # elevation tangents are clipped to +-this before the search


def sample_heights(terrain: Terrain, x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
    """Bilinear terrain height (float32 m) at map points of any 2-D shape; far below the datum off-grid."""
    col, row = terrain.map_to_pixel(x_m, y_m)
    return cv2.remap(terrain.height, col.astype(np.float32), row.astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=_OUTSIDE)


def march_distances(min_m: float, max_m: float, step_m: float) -> np.ndarray:
    """Horizontal sample distances (m), uniform from ``min_m`` to ``max_m``."""
    if not 0 < min_m < max_m or step_m <= 0:
        raise ValueError(f"march distances need 0 < min < max and step > 0, got {min_m}, {max_m}, {step_m}")
    return np.arange(min_m, max_m + 0.5 * step_m, step_m)


def column_hits(terrain: Terrain, x0: float, y0: float, z0: float, azimuth_rad: np.ndarray,
                tan_elevation: np.ndarray, distances: np.ndarray) -> np.ndarray:
    """Horizontal distance (m) at which each ray first meets the terrain; NaN when it does not within range.

    ``azimuth_rad`` (C,) are map-frame directions (CCW from +x) of the columns; ``tan_elevation`` is (R,) for
    rays shared by every column or (C, R); sensor at (x0, y0, z0) in the map frame.
    """
    az = np.asarray(azimuth_rad, dtype=float)
    d = np.asarray(distances, dtype=float)
    xs = x0 + np.cos(az)[:, None] * d[None, :]
    ys = y0 + np.sin(az)[:, None] * d[None, :]
    rise = sample_heights(terrain, xs, ys).astype(np.float64) - z0          # (C, S)
    horizon = np.maximum.accumulate(np.clip(rise / d[None, :], -_TAN_CLIP, _TAN_CLIP), axis=1)
    n_cols, n_steps = horizon.shape
    tan_e = np.broadcast_to(np.asarray(tan_elevation, dtype=float), (n_cols, np.shape(tan_elevation)[-1]))
    offset = (4.0 * _TAN_CLIP * np.arange(n_cols))[:, None]
    k = np.searchsorted((horizon + offset).ravel(), (np.clip(tan_e, -_TAN_CLIP, _TAN_CLIP) + offset).ravel())
    k = k.reshape(tan_e.shape) - (n_steps * np.arange(n_cols))[:, None]
    hit = k < n_steps
    k0 = np.clip(k - 1, 0, n_steps - 1)
    k1 = np.clip(k, 0, n_steps - 1)
    rows = np.arange(n_cols)[:, None]
    # gap between terrain and ray at the two samples bracketing the crossing
    f0 = rise[rows, k0] - d[k0] * tan_e
    f1 = rise[rows, k1] - d[k1] * tan_e
    frac = np.where(k > 0, np.clip(-f0 / np.maximum(f1 - f0, 1e-12), 0.0, 1.0), 0.0)
    d_hit = d[k0] + frac * (d[k1] - d[k0])
    return np.where(hit, d_hit, np.nan)
