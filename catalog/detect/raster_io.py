"""Reading detector inputs: GeoTIFF / PDS images and DEMs (rasterio) and plain PNG / JPEG images (OpenCV).

Every reader returns a :class:`Raster` (single band, float32, NaN = no data, row 0 = north) or
raises a one-line ``ValueError`` / ``FileNotFoundError`` that starts with the file name.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import rasterio
from affine import Affine
from pyproj import CRS
from rasterio.errors import RasterioIOError
from rasterio.warp import Resampling, reproject

from catalog.crs import require_lunar

LOG = logging.getLogger(__name__)

PLAIN_IMAGE_SUFFIXES = {".png", ".jpg", ".jpeg"}
SUN_AZIMUTH_TAG = "SUN_AZIMUTH_DEG"
SUN_INCIDENCE_TAG = "SUN_INCIDENCE_DEG"


@dataclass(frozen=True)
class Raster:
    """One band of a raster file.

    data: (H, W) float32, NaN where there is no data. transform: pixel (col, row) corner -> map
    coordinates (None for plain images). crs: lunar CRS (None for plain images).
    sun_azimuth_deg / sun_incidence_deg: from the file's tags, when present.
    """

    data: np.ndarray
    source: str
    transform: Affine | None = None
    crs: CRS | None = None
    sun_azimuth_deg: float | None = None
    sun_incidence_deg: float | None = None

    @property
    def georeferenced(self) -> bool:
        """True when the raster has a transform and a CRS."""
        return self.transform is not None and self.crs is not None


def _tag_float(tags: dict, key: str, source: str) -> float | None:
    if key not in tags:
        return None
    try:
        return float(tags[key])
    except ValueError:
        raise ValueError(f"{source}: tag {key}={tags[key]!r} is not a number") from None


def _check_exists(path: Path) -> None:
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    if path.stat().st_size == 0:
        raise ValueError(f"{path}: file is empty")


def _read_plain(path: Path) -> Raster:
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None or image.size == 0:
        raise ValueError(f"{path}: cannot decode the image (corrupt or not a PNG/JPEG)")
    if image.ndim == 3:
        image = cv2.cvtColor(image[..., :3], cv2.COLOR_BGR2GRAY)
    return Raster(data=image.astype(np.float32), source=str(path))


def _read_geo(path: Path) -> Raster:
    try:
        with rasterio.open(path) as ds:
            band = ds.read(1, masked=True)
            scale, offset = ds.scales[0] or 1.0, ds.offsets[0] or 0.0
            tags = ds.tags()
            transform, crs = ds.transform, ds.crs
    except RasterioIOError as exc:
        raise ValueError(f"{path}: cannot read the raster ({str(exc).splitlines()[0]})") from None
    if band.size == 0:
        raise ValueError(f"{path}: raster is empty")
    data = band.astype(np.float32).filled(np.nan) * np.float32(scale) + np.float32(offset)
    if crs is None:  # a plain TIFF: treated like a PNG (pixel coordinates, --resolution needed)
        return Raster(data=data, source=str(path))
    lunar = require_lunar(crs.to_wkt(), str(path))
    if transform.b != 0 or transform.d != 0 or transform.e >= 0:
        raise ValueError(f"{path}: only north-up rasters are supported (transform {tuple(transform)[:6]})")
    return Raster(data=data, source=str(path), transform=transform, crs=lunar,
                  sun_azimuth_deg=_tag_float(tags, SUN_AZIMUTH_TAG, str(path)),
                  sun_incidence_deg=_tag_float(tags, SUN_INCIDENCE_TAG, str(path)))


def read_raster(path: str | Path) -> Raster:
    """Read band 1 of an image or DEM: PNG / JPEG by OpenCV, anything else (GeoTIFF, PDS .LBL) by rasterio."""
    path = Path(path)
    _check_exists(path)
    raster = _read_plain(path) if path.suffix.lower() in PLAIN_IMAGE_SUFFIXES else _read_geo(path)
    if not np.isfinite(raster.data).any():
        raise ValueError(f"{path}: no valid pixels (all no-data)")
    return raster


def resample_to(raster: Raster, target: Raster) -> Raster:
    """``raster`` bilinearly resampled onto ``target``'s grid (both georeferenced; NaN outside)."""
    if not (raster.georeferenced and target.georeferenced):
        if raster.data.shape != target.data.shape:
            raise ValueError(f"{raster.source}: without georeferencing it must have the image's shape "
                             f"{target.data.shape}, got {raster.data.shape}")
        return raster
    if raster.data.shape == target.data.shape and raster.transform.almost_equals(target.transform) \
            and raster.crs == target.crs:
        return raster
    LOG.info("%s: resampling onto the grid of %s", raster.source, target.source)
    out = np.full(target.data.shape, np.nan, np.float32)
    reproject(raster.data, out, src_transform=raster.transform, src_crs=raster.crs.to_wkt(), src_nodata=np.nan,
              dst_transform=target.transform, dst_crs=target.crs.to_wkt(), dst_nodata=np.nan,
              resampling=Resampling.bilinear)
    return Raster(data=out, source=raster.source, transform=target.transform, crs=target.crs)
