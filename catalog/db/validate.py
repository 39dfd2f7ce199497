"""Validation of catalog tiles: in memory before writing, and of a whole catalog directory on disk.

The onboard reader does the cheap part (schema version and column types) on every read; this module
adds the value checks, the GeoParquet metadata checks and the manifest content hashes.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import shapely

from onboard.tile_schema import GEO_METADATA_KEY, GEOMETRY_COLUMN, GEOPARQUET_VERSION, TILE_SCHEMA
from onboard.tiles import TileCatalog, read_tile_file

COORD_TOLERANCE_DEG = 1e-9


def check_table(table: pa.Table, name: str, bounds_m: tuple[float, float, float, float] | None = None) -> None:
    """Raise ``ValueError`` starting with ``name`` when ``table`` breaks the tile schema or its value rules.

    Rules: exact schema, no nulls, finite centres inside ``bounds_m`` (half-open, metres), diameter > 0,
    confidence in [0, 1], unique crater ids, WKB points equal to (lon_deg, lat_deg).
    """
    if not table.schema.equals(TILE_SCHEMA, check_metadata=False):
        raise ValueError(f"{name}: schema differs from onboard.tile_schema.TILE_SCHEMA")
    nulls = [c for c in table.column_names if table.column(c).null_count]
    if nulls:
        raise ValueError(f"{name}: null values in {nulls}")
    col = {c: table.column(c).to_numpy() for c in ("crater_id", "x_m", "y_m", "diameter_m", "confidence",
                                                  "lon_deg", "lat_deg")}
    if not (np.isfinite(col["x_m"]).all() and np.isfinite(col["y_m"]).all()):
        raise ValueError(f"{name}: non-finite crater centres")
    if not (col["diameter_m"] > 0).all():
        raise ValueError(f"{name}: diameter_m must be > 0")
    if not ((col["confidence"] >= 0) & (col["confidence"] <= 1)).all():
        raise ValueError(f"{name}: confidence outside [0, 1]")
    if len(np.unique(col["crater_id"])) != len(col["crater_id"]):
        raise ValueError(f"{name}: duplicate crater_id values")
    if bounds_m is not None:
        xmin, ymin, xmax, ymax = bounds_m
        inside = (col["x_m"] >= xmin) & (col["x_m"] < xmax) & (col["y_m"] >= ymin) & (col["y_m"] < ymax)
        if not inside.all():
            raise ValueError(f"{name}: {int((~inside).sum())} craters outside tile bounds {list(bounds_m)}")
    if table.num_rows:
        coords = shapely.get_coordinates(shapely.from_wkb(table.column(GEOMETRY_COLUMN).to_numpy(False)))
        if not (np.allclose(coords[:, 0], col["lon_deg"], atol=COORD_TOLERANCE_DEG)
                and np.allclose(coords[:, 1], col["lat_deg"], atol=COORD_TOLERANCE_DEG)):
            raise ValueError(f"{name}: geometry points differ from lon_deg/lat_deg")


def read_geo_metadata(path: str | Path) -> dict[str, Any]:
    """The parsed GeoParquet ``geo`` metadata of a Parquet file; ``ValueError`` naming the file if absent."""
    meta = pq.read_schema(path).metadata or {}
    if GEO_METADATA_KEY not in meta:
        raise ValueError(f"{path}: no GeoParquet 'geo' metadata")
    return json.loads(meta[GEO_METADATA_KEY])


def validate_tile_file(path: str | Path, bounds_m: tuple[float, float, float, float] | None = None) -> int:
    """Fully validate one tile file on disk; returns its crater count. ``ValueError`` names the file."""
    read_tile_file(path)  # schema version, column types, readability
    table = pq.read_table(path)
    check_table(table, str(path), bounds_m)
    geo = read_geo_metadata(path)
    column = geo.get("columns", {}).get(GEOMETRY_COLUMN, {})
    if geo.get("version") != GEOPARQUET_VERSION or column.get("encoding") != "WKB" or "crs" not in column:
        raise ValueError(f"{path}: 'geo' metadata is not GeoParquet {GEOPARQUET_VERSION} WKB with a CRS")
    if table.num_rows and "bbox" in column:
        lon, lat = table.column("lon_deg").to_numpy(), table.column("lat_deg").to_numpy()
        box = column["bbox"]
        if lon.min() < box[0] or lat.min() < box[1] or lon.max() > box[2] or lat.max() > box[3]:
            raise ValueError(f"{path}: points lie outside the 'geo' bbox {box}")
    return table.num_rows


def validate_catalog(catalog_dir: str | Path) -> dict[str, Any]:
    """Validate a catalog directory: manifest, each tile's content hash, count and contents.

    Returns ``{"n_tiles", "n_craters", "missing"}``; raises ``ValueError`` naming the first bad file.
    Missing tile files are reported, not raised (the onboard reader treats them as empty).
    """
    catalog = TileCatalog(catalog_dir)
    manifest = json.loads((catalog.catalog_dir / "manifest.json").read_text(encoding="utf-8"))
    hashes = {t["tile_id"]: t.get("sha256") for t in manifest["tiles"]}
    total, missing = 0, []
    for entry in catalog.tiles:
        path = catalog.catalog_dir / entry.path
        if not path.is_file():
            missing.append(entry.tile_id)
            continue
        if hashes[entry.tile_id] != hashlib.sha256(path.read_bytes()).hexdigest():
            raise ValueError(f"{path}: content hash differs from the manifest")
        n = validate_tile_file(path, entry.bounds_m)
        if n != entry.n_craters:
            raise ValueError(f"{path}: {n} craters, manifest says {entry.n_craters}")
        total += n
    return {"n_tiles": len(catalog.tiles), "n_craters": total, "missing": missing}
