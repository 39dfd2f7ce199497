"""Lunar coordinate reference systems shared by the ground side and the simulator.

Every site uses a site-centred projected CRS on the IAU 2015 Moon sphere
(IAU_2015:30100, R = 1737400 m): a Transverse Mercator projection centred on the
site so that the map frame is metres, x east, y north, with negligible scale
error over tens of km.
"""
from __future__ import annotations

import numpy as np
from pyproj import CRS, Transformer
from pyproj.crs import ProjectedCRS
from pyproj.crs.coordinate_operation import TransverseMercatorConversion

MOON_RADIUS_M = 1737400.0
MOON_GEOGRAPHIC = "IAU_2015:30100"


def moon_geographic_crs() -> CRS:
    """The planetocentric, east-positive geographic CRS of the IAU 2015 Moon sphere."""
    return CRS.from_user_input(MOON_GEOGRAPHIC)


def site_crs(lon0_deg: float, lat0_deg: float, name: str = "LunarNav site") -> CRS:
    """Site-centred Transverse Mercator CRS on the Moon sphere (metres, x east, y north).

    ``lon0_deg``/``lat0_deg`` are the planetocentric site centre (east-positive degrees).
    """
    if not (-90.0 < lat0_deg < 90.0) or not np.isfinite(lon0_deg):
        raise ValueError(f"site centre out of range: lon={lon0_deg}, lat={lat0_deg}")
    conversion = TransverseMercatorConversion(
        latitude_natural_origin=lat0_deg,
        longitude_natural_origin=lon0_deg,
        false_easting=0.0,
        false_northing=0.0,
        scale_factor_natural_origin=1.0,
    )
    return ProjectedCRS(conversion=conversion, geodetic_crs=moon_geographic_crs(), name=name)


def is_lunar(crs: CRS | str | None) -> bool:
    """True when ``crs`` is defined on the Moon (sphere or ellipsoid of radius ~1737.4 km)."""
    if crs is None:
        return False
    crs = CRS.from_user_input(crs)
    ellipsoid = crs.ellipsoid
    if ellipsoid is None:
        return False
    return abs(ellipsoid.semi_major_metre - MOON_RADIUS_M) < 5000.0


def require_lunar(crs: CRS | str | None, source: str) -> CRS:
    """Return ``crs`` as a pyproj CRS or raise ``ValueError`` naming ``source`` when it is not lunar."""
    if crs is None:
        raise ValueError(f"{source}: raster has no CRS; expected a lunar projected CRS (IAU_2015:30100 based)")
    parsed = CRS.from_user_input(crs)
    if not is_lunar(parsed):
        raise ValueError(f"{source}: CRS '{parsed.name}' is not lunar; expected one based on IAU_2015:30100")
    return parsed


def map_to_lonlat(crs: CRS, x_m: np.ndarray, y_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Convert map-frame metres in ``crs`` to planetocentric lon/lat degrees (east-positive)."""
    tr = Transformer.from_crs(crs, crs.geodetic_crs, always_xy=True)
    lon, lat = tr.transform(np.asarray(x_m, float), np.asarray(y_m, float))
    return np.asarray(lon), np.asarray(lat)


def lonlat_to_map(crs: CRS, lon_deg: np.ndarray, lat_deg: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Convert planetocentric lon/lat degrees to map-frame metres in ``crs``."""
    tr = Transformer.from_crs(crs.geodetic_crs, crs, always_xy=True)
    x, y = tr.transform(np.asarray(lon_deg, float), np.asarray(lat_deg, float))
    return np.asarray(x), np.asarray(y)
