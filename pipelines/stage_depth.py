"""Crater depth from a DEM, for craters the detector left without one.

depth = median height on the rim ring - lowest height on the floor disc, both sampled bilinearly in
the DEM (metres, site CRS). DEMs are tried in order (e.g. the 0.2 m ortho DEM, then the orbital DTM);
a crater gets the first DEM in which it spans ``min_dem_px`` pixels and all samples are valid.
"""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import rasterio
from scipy.ndimage import map_coordinates

from pipelines.stage_config import DepthConfig

N_ANGLES = 32


def _ring_offsets(radii_frac: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    theta = np.linspace(0.0, 2.0 * np.pi, N_ANGLES, endpoint=False)
    r, t = np.meshgrid(radii_frac, theta, indexing="ij")
    return (r * np.cos(t)).ravel(), (r * np.sin(t)).ravel()


def dem_depths(x_m: np.ndarray, y_m: np.ndarray, diameter_m: np.ndarray, dem_path: str | Path,
               config: DepthConfig) -> np.ndarray:
    """Depth (m) of each crater measured in one DEM; NaN where too small for it, outside or on nodata."""
    with rasterio.open(dem_path) as dem:
        height = dem.read(1, masked=True).astype(np.float64).filled(np.nan)
        inverse, res = ~dem.transform, float(dem.res[0])
    cols, rows = inverse @ (np.asarray(x_m, float), np.asarray(y_m, float))
    cols, rows = cols - 0.5, rows - 0.5  # pixel-centre coordinates for map_coordinates
    radius_px = np.asarray(diameter_m, float) / 2.0 / res
    rim_dx, rim_dy = _ring_offsets(np.linspace(*config.rim_ring, 3))
    floor_dx, floor_dy = _ring_offsets(np.linspace(0.0, config.floor_radius_frac, 3))

    def sample(dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
        c = cols[:, None] + radius_px[:, None] * dx[None, :]
        r = rows[:, None] - radius_px[:, None] * dy[None, :]  # y north = row up
        return map_coordinates(height, [r.ravel(), c.ravel()], order=1, cval=np.nan).reshape(c.shape)

    rim, floor = sample(rim_dx, rim_dy), sample(floor_dx, floor_dy)
    valid = (2.0 * radius_px >= config.min_dem_px) & np.isfinite(rim).all(axis=1) & np.isfinite(floor).all(axis=1)
    depth = np.full(len(cols), np.nan)
    depth[valid] = np.median(rim[valid], axis=1) - floor[valid].min(axis=1)
    return depth


def fill_depths(craters: pd.DataFrame, dems: Sequence[tuple[str | Path, float]], config: DepthConfig) -> pd.DataFrame:
    """Fill NaN ``depth_m`` (and its ``sigma_depth_m``) from ``dems`` = [(path, vertical 1-sigma m), ...]
    in priority order. Adds ``depth_source`` (the DEM file name, "detector" or "")."""
    out = craters.copy()
    for column in ("depth_m", "sigma_depth_m"):
        out[column] = out[column].astype(np.float64) if column in out else np.nan
    source = np.where(np.isfinite(out.depth_m.to_numpy(float)), "detector", "").astype(object)
    for path, sigma in dems:
        todo = ~np.isfinite(out.depth_m.to_numpy(float))
        if not todo.any():
            break
        depth = dem_depths(out.x_m.to_numpy()[todo], out.y_m.to_numpy()[todo], out.diameter_m.to_numpy()[todo],
                           path, config)
        got = np.flatnonzero(todo)[np.isfinite(depth)]
        out.loc[out.index[got], "depth_m"] = depth[np.isfinite(depth)]
        out.loc[out.index[got], "sigma_depth_m"] = sigma * np.sqrt(2.0)  # rim and floor each carry the noise
        source[got] = Path(path).name
    out["depth_source"] = source
    return out
