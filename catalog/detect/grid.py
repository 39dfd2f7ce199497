"""Pixel grid geometry for detection: ground resolution, pixel anisotropy, map and lon/lat coordinates.

The detectors work in pixels and measure diameters along a column (pixel height). For projections
whose scale differs along rows and columns (the equirectangular LOLA grid: pixels are cos(lat)
narrower on the ground than tall), ``x_scale`` gives per row the ground width / ground height of
a pixel, from pyproj's projection scale factors. Plain images get a pixel-based map frame:
``x_m = (col + 0.5) * res``, ``y_m = -(row + 0.5) * res`` (origin at the top-left corner, y north).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from affine import Affine
from pyproj import CRS, Proj

from catalog.crs import MOON_RADIUS_M, map_to_lonlat

#: anisotropy below which pixels count as square
SQUARE_TOLERANCE = 0.01
#: rows whose pixels are narrower than this fraction of their height are not searched (polar rows)
MIN_X_SCALE = 0.2


def _angle_close(a_deg: float, b_deg: float, tol_deg: float = 0.01) -> bool:
    return abs((a_deg - b_deg + 180.0) % 360.0 - 180.0) < tol_deg


@dataclass(frozen=True)
class PixelGrid:
    """Geometry of one raster grid.

    shape: (rows, cols). transform: pixel corner -> map coordinates. crs: lunar CRS or None.
    resolution_m: ground size of a pixel along a column, metres. x_scale: (rows,) ground width /
    height of a pixel, or None for square pixels. wraps: the grid spans 360 degrees of longitude.
    """

    shape: tuple[int, int]
    transform: Affine
    crs: CRS | None
    resolution_m: float
    x_scale: np.ndarray | None
    wraps: bool

    @classmethod
    def build(cls, shape: tuple[int, int], resolution_m: float | None = None, transform: Affine | None = None,
              crs: CRS | None = None) -> "PixelGrid":
        """Grid of a georeferenced raster (``transform`` and ``crs``) or of a plain one (``resolution_m``).

        For georeferenced rasters ``resolution_m`` may be given as a check: it must agree with the
        transform within 1 %, else ``ValueError``.
        """
        if resolution_m is not None and not (np.isfinite(resolution_m) and resolution_m > 0):
            raise ValueError(f"resolution_m: expected a positive number of metres per pixel, got {resolution_m}")
        if transform is None or crs is None:
            if resolution_m is None:
                raise ValueError("resolution_m: required for a raster without georeferencing")
            return cls(shape, Affine(resolution_m, 0, 0, 0, -resolution_m, 0), None, float(resolution_m), None, False)
        crs = CRS.from_user_input(crs)
        rows = np.arange(shape[0]) + 0.5
        mid_col = shape[1] / 2.0
        xs, ys = transform @ (np.full_like(rows, mid_col), rows)
        if crs.is_geographic:
            lon, lat = np.asarray(xs, float), np.asarray(ys, float)
            height_m = np.radians(abs(transform.e)) * MOON_RADIUS_M * np.ones_like(rows)
            width_m = np.radians(abs(transform.a)) * MOON_RADIUS_M * np.cos(np.radians(lat))
            wraps = abs(abs(transform.a) * shape[1] - 360.0) < 0.36
        else:
            lon, lat = map_to_lonlat(crs, xs, ys)
            factors = Proj(crs).get_factors(lon, lat)
            height_m = abs(transform.e) / np.asarray(factors.meridional_scale)
            width_m = abs(transform.a) / np.asarray(factors.parallel_scale)
            # a global grid: its left and right edges meet, half-way across is 180 degrees away
            row_mid = shape[0] / 2.0
            edge_x, edge_y = transform @ (np.array([0.0, shape[1] / 2.0, shape[1]]), np.full(3, row_mid))
            edge_lon = map_to_lonlat(crs, edge_x, edge_y)[0]
            wraps = bool(_angle_close(edge_lon[2], edge_lon[0]) and _angle_close(edge_lon[1], edge_lon[0] + 180.0))
        resolution = float(np.median(height_m))
        if resolution_m is not None and abs(resolution_m / resolution - 1.0) > 0.01:
            raise ValueError(f"resolution_m: {resolution_m} m/px disagrees with the raster's georeferencing "
                             f"({resolution:.4g} m/px)")
        x_scale = np.asarray(width_m / height_m, float)
        if np.all(np.abs(x_scale - 1.0) < SQUARE_TOLERANCE):
            x_scale = None
        return cls(shape, transform, crs, resolution, x_scale, bool(wraps))

    def searchable_rows(self) -> np.ndarray:
        """(rows,) bool: rows whose pixels are not too anisotropic to search."""
        if self.x_scale is None:
            return np.ones(self.shape[0], bool)
        return self.x_scale >= MIN_X_SCALE

    def to_map(self, col: np.ndarray, row: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel centres (col, row; integers = pixel centres) -> map coordinates of the CRS."""
        x, y = self.transform @ (np.asarray(col, float) + 0.5, np.asarray(row, float) + 0.5)
        return np.asarray(x, float), np.asarray(y, float)

    def to_lonlat(self, col: np.ndarray, row: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel centres -> planetocentric lon/lat degrees (requires a CRS)."""
        if self.crs is None:
            raise ValueError("crs: lon/lat needs a georeferenced raster")
        x, y = self.to_map(col, row)
        if self.crs.is_geographic:
            return x, y
        return map_to_lonlat(self.crs, x, y)
