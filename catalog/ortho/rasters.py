"""GeoTIFF input (orbital ortho-image and DTM, lunar CRS checks) and Cloud-Optimized GeoTIFF output."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import rasterio
from affine import Affine
from pyproj import CRS
from scipy.ndimage import map_coordinates

from catalog.atomic import atomic_path
from catalog.crs import require_lunar


@dataclass
class GeoRaster:
    """A single-band raster in the map frame: ``data[row, col]``, row 0 = north edge."""

    data: np.ndarray
    transform: Affine
    crs: CRS

    @property
    def res_m(self) -> float:
        """Pixel size (m)."""
        return float(self.transform.a)

    def xy_to_colrow(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Map metres -> fractional (col, row) of pixel centres."""
        col, row = ~self.transform @ (np.asarray(x, float), np.asarray(y, float))
        return np.asarray(col) - 0.5, np.asarray(row) - 0.5

    def colrow_to_xy(self, col: np.ndarray, row: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fractional (col, row) of pixel centres -> map metres."""
        x, y = self.transform @ (np.asarray(col, float) + 0.5, np.asarray(row, float) + 0.5)
        return np.asarray(x), np.asarray(y)

    def sample(self, x: np.ndarray, y: np.ndarray, order: int = 1) -> np.ndarray:
        """Interpolated values at map points (m); NaN outside the raster."""
        col, row = self.xy_to_colrow(x, y)
        return map_coordinates(self.data.astype(np.float64), [np.ravel(row), np.ravel(col)], order=order,
                               mode="constant", cval=np.nan).reshape(np.shape(x))

    def bounds(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the raster's outer edges (m)."""
        h, w = self.data.shape
        x0, y0 = self.transform @ (0, 0)
        x1, y1 = self.transform @ (w, h)
        return min(x0, x1), min(y0, y1), max(x0, x1), max(y0, y1)


def read_raster(path: Path, what: str) -> GeoRaster:
    """Band 1 of a lunar GeoTIFF as float32 (nodata -> NaN); ``what`` names the argument in errors."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: {what} GeoTIFF not found")
    with rasterio.open(path) as ds:
        crs = require_lunar(ds.crs.to_wkt() if ds.crs else None, f"{path} ({what})")
        data = ds.read(1).astype(np.float32)
        if ds.nodata is not None:
            data[data == ds.nodata] = np.nan
        if ds.transform.b != 0 or ds.transform.d != 0 or ds.transform.e >= 0:
            raise ValueError(f"{path} ({what}): raster must be north-up (rotation-free transform)")
        return GeoRaster(data, ds.transform, crs)


def read_site_rasters(orbital_tif: Path, dtm_tif: Path) -> tuple[GeoRaster, GeoRaster]:
    """Orbital ortho-image and DTM; ValueError when either is not lunar or their CRSs differ."""
    orbital = read_raster(orbital_tif, "--orbital")
    dtm = read_raster(dtm_tif, "--dtm")
    if not dtm.crs.equals(orbital.crs, ignore_axis_order=True):
        raise ValueError(f"{dtm_tif} (--dtm): CRS '{dtm.crs.name}' differs from the orbital image's "
                         f"'{orbital.crs.name}'; reproject the DTM to the orbital CRS")
    if not np.isfinite(dtm.data).any():
        raise ValueError(f"{dtm_tif} (--dtm): no valid heights")
    return orbital, dtm


def write_cog(path: Path, data: np.ndarray, transform: Affine, crs: CRS, nodata: float | int | None,
              description: str) -> None:
    """Write a single-band Cloud-Optimized GeoTIFF atomically (DEFLATE, 512 px tiles, overviews)."""
    with atomic_path(path) as tmp:
        with rasterio.open(tmp, "w", driver="COG", width=data.shape[1], height=data.shape[0], count=1,
                           dtype=data.dtype, crs=crs.to_wkt(), transform=transform, nodata=nodata,
                           BLOCKSIZE=512, COMPRESS="DEFLATE", OVERVIEWS="AUTO") as ds:
            ds.write(data, 1)
            ds.set_band_description(1, description)
