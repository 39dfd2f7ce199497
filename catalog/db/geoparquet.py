"""GeoParquet 1.1 pieces for point tiles: WKB geometry, the bbox covering column and the ``geo`` metadata.

Geometry is stored in planetocentric lon/lat degrees (x = longitude east-positive, y = latitude, the
axis order GeoParquet mandates whatever the CRS's declared axis order) on the IAU 2015 Moon sphere.
"""
from __future__ import annotations

from typing import Any

import numpy as np
import pyarrow as pa
import shapely
from pyproj import CRS

from onboard.tile_schema import BBOX_COLUMN, BBOX_TYPE, GEOMETRY_COLUMN, GEOPARQUET_VERSION


def point_wkb(lon_deg: np.ndarray, lat_deg: np.ndarray) -> pa.Array:
    """ISO WKB points (little endian, 2D) for the given lon/lat degrees, as a pyarrow binary array."""
    points = shapely.points(np.asarray(lon_deg, float), np.asarray(lat_deg, float))
    return pa.array(shapely.to_wkb(points, byte_order=1, output_dimension=2), type=pa.binary())


def point_bbox(lon_deg: np.ndarray, lat_deg: np.ndarray) -> pa.StructArray:
    """The GeoParquet 1.1 bbox covering struct of points (xmin = xmax = lon, ymin = ymax = lat)."""
    lon = pa.array(np.asarray(lon_deg, float), type=pa.float64())
    lat = pa.array(np.asarray(lat_deg, float), type=pa.float64())
    return pa.StructArray.from_arrays([lon, lat, lon, lat], fields=list(BBOX_TYPE))


def geo_metadata(geographic_crs: CRS, lon_deg: np.ndarray, lat_deg: np.ndarray) -> dict[str, Any]:
    """The ``geo`` file metadata of one point tile: PROJJSON CRS, bbox of its points, covering column.

    The bbox is omitted for an empty tile (the spec makes it optional).
    """
    column: dict[str, Any] = {
        "encoding": "WKB",
        "geometry_types": ["Point"],
        "crs": geographic_crs.to_json_dict(),
        "edges": "planar",
        "covering": {"bbox": {key: [BBOX_COLUMN, key] for key in ("xmin", "ymin", "xmax", "ymax")}},
    }
    if len(lon_deg):
        column["bbox"] = [float(np.min(lon_deg)), float(np.min(lat_deg)),
                          float(np.max(lon_deg)), float(np.max(lat_deg))]
    return {"version": GEOPARQUET_VERSION, "primary_column": GEOMETRY_COLUMN, "columns": {GEOMETRY_COLUMN: column}}
