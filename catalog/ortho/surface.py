"""Refined surface: the orbital DTM resampled to a finer grid and corrected with triangulated SfM points.

The correction (SfM height minus DTM height) is averaged by normalised Gaussian convolution, so it is
applied where the descent saw the ground densely (under the low frames) and fades to zero elsewhere.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
from rasterio.transform import from_origin
from scipy.ndimage import gaussian_filter

from catalog.ortho.config import SurfaceConfig
from catalog.ortho.rasters import GeoRaster

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Grid:
    """A north-up output grid: west/north edges (m), spacing (m) and shape (rows, cols)."""

    x_west: float
    y_north: float
    res_m: float
    shape: tuple[int, int]

    @classmethod
    def covering(cls, bounds: tuple[float, float, float, float], res_m: float) -> "Grid":
        """Smallest grid of spacing ``res_m`` aligned to multiples of ``res_m`` that covers ``bounds``."""
        xmin, ymin, xmax, ymax = bounds
        x0, y1 = np.floor(xmin / res_m) * res_m, np.ceil(ymax / res_m) * res_m
        cols = int(np.ceil((xmax - x0) / res_m))
        rows = int(np.ceil((y1 - ymin) / res_m))
        return cls(float(x0), float(y1), res_m, (rows, cols))

    @property
    def transform(self):
        """Affine transform (rasterio)."""
        return from_origin(self.x_west, self.y_north, self.res_m, self.res_m)

    def centres(self, rows: slice = slice(None), cols: slice = slice(None)) -> tuple[np.ndarray, np.ndarray]:
        """Map coordinates (m) of the pixel centres in a window, as 2-D arrays."""
        r = np.arange(self.shape[0])[rows]
        c = np.arange(self.shape[1])[cols]
        return np.meshgrid(self.x_west + (c + 0.5) * self.res_m, self.y_north - (r + 0.5) * self.res_m)


def refine_dem(dtm: GeoRaster, points: np.ndarray, grid: Grid, cfg: SurfaceConfig) -> tuple[np.ndarray, np.ndarray]:
    """Refined heights (m) on ``grid`` and the per-cell support weight of the SfM correction (0..1).

    ``points``: (N, 3) map-frame tie points (m), already filtered for reprojection error.
    """
    x, y = grid.centres()
    base = dtm.sample(x, y, order=3).astype(np.float32)
    if len(points) == 0:
        return base, np.zeros_like(base)
    r = points[:, 2] - dtm.sample(points[:, 0], points[:, 1], order=3)
    ok = np.isfinite(r)
    med = np.median(r[ok])
    mad = 1.4826 * np.median(np.abs(r[ok] - med)) + 1e-3
    ok &= np.abs(r - med) < 4 * mad
    col = ((points[ok, 0] - grid.x_west) / grid.res_m).astype(int)
    row = ((grid.y_north - points[ok, 1]) / grid.res_m).astype(int)
    inside = (row >= 0) & (row < grid.shape[0]) & (col >= 0) & (col < grid.shape[1])
    total = np.zeros(grid.shape)
    count = np.zeros(grid.shape)
    np.add.at(total, (row[inside], col[inside]), r[ok][inside])
    np.add.at(count, (row[inside], col[inside]), 1.0)
    sigma_px = cfg.correction_sigma_m / grid.res_m
    total = gaussian_filter(total, sigma_px)
    count = gaussian_filter(count, sigma_px)
    # support: expected points inside one correction cell, relative to the required minimum
    cell = count * (2 * np.pi * sigma_px ** 2)
    support = np.clip(cell / cfg.min_points_per_cell - 1.0, 0.0, 1.0)
    corr = np.where(count > 0, total / np.maximum(count, 1e-12), 0.0)
    log.info("refined DEM: %d SfM points used, correction median %.2f m, %.0f%% of cells supported",
             int(inside.sum()), med, 100 * float((support > 0).mean()))
    return (base + support * corr).astype(np.float32), support.astype(np.float32)
