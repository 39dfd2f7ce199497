"""Crater catalog tile format shared by the ground writer (``catalog.db``) and the onboard reader.

One GeoParquet 1.1 file per square tile of the site's projected CRS, plus a ``manifest.json``
in the catalog directory. This module holds only constants and the pyarrow schema (no I/O), so the
flight reader and the ground writer cannot drift apart. Bump ``SCHEMA_VERSION`` whenever a column
is added, removed or changes type; readers refuse tiles of another version.
"""
from __future__ import annotations

import pyarrow as pa

SCHEMA_VERSION = "1.0.0"
MANIFEST_NAME = "manifest.json"
GEOPARQUET_VERSION = "1.1.0"
# Parquet key-value metadata keys
GEO_METADATA_KEY = b"geo"
LUNARNAV_METADATA_KEY = b"lunarnav"  # JSON: schema_version, tile_id, bounds_m

GEOMETRY_COLUMN = "geometry"
BBOX_COLUMN = "bbox"

BBOX_TYPE = pa.struct([
    pa.field("xmin", pa.float64(), nullable=False),
    pa.field("ymin", pa.float64(), nullable=False),
    pa.field("xmax", pa.float64(), nullable=False),
    pa.field("ymax", pa.float64(), nullable=False),
])

#: Every tile file has exactly these columns, in this order. Units: metres (site CRS, x east,
#: y north), degrees (planetocentric, east-positive lon), confidence in [0, 1].
TILE_SCHEMA = pa.schema([
    pa.field("crater_id", pa.int64(), nullable=False),        # stable across rebuilds (hash of position, size)
    pa.field("x_m", pa.float64(), nullable=False),
    pa.field("y_m", pa.float64(), nullable=False),
    pa.field("lon_deg", pa.float64(), nullable=False),
    pa.field("lat_deg", pa.float64(), nullable=False),
    pa.field("diameter_m", pa.float32(), nullable=False),
    pa.field("depth_m", pa.float32(), nullable=False),         # NaN when unknown
    pa.field("sigma_xy_m", pa.float32(), nullable=False),
    pa.field("sigma_diameter_m", pa.float32(), nullable=False),
    pa.field("sigma_depth_m", pa.float32(), nullable=False),   # NaN when depth unknown
    pa.field("confidence", pa.float32(), nullable=False),
    pa.field("detector", pa.string(), nullable=False),         # e.g. "cnn", "classical", "fused"
    pa.field("source", pa.string(), nullable=False),           # image id the crater was measured on
    pa.field("tile_id", pa.string(), nullable=False),
    pa.field(GEOMETRY_COLUMN, pa.binary(), nullable=False),    # WKB point (lon, lat)
    pa.field(BBOX_COLUMN, BBOX_TYPE, nullable=False),          # GeoParquet 1.1 covering (lon/lat degrees)
])

#: Columns the onboard reader loads, and the keys of ``onboard.tiles.read_craters``'s result.
READER_COLUMNS = {
    "x": "x_m",
    "y": "y_m",
    "diameter": "diameter_m",
    "depth": "depth_m",
    "sigma": "sigma_xy_m",
    "ids": "crater_id",
}


def tile_id_for_index(ix: int, iy: int) -> str:
    """Tile id of grid cell (ix, iy): the cell spans [ix*size, (ix+1)*size) east, same for y north."""
    return f"x{ix:+05d}_y{iy:+05d}"
