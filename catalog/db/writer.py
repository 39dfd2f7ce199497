"""Write a crater table as a tiled GeoParquet 1.1 catalog: one file per square tile plus ``manifest.json``.

Tiles are cells of a grid of ``tile_size_m`` squares aligned on the site CRS origin; a crater belongs
to the cell holding its centre (half-open [min, max)), so no crater is stored twice. Files live in
hive-style folders ``tile_id=<id>/part-0.parquet``. Every tile carries its own ``geo`` metadata.
"""
from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
from pyproj import CRS

from catalog.atomic import atomic_path, write_text_atomic
from catalog.crs import map_to_lonlat, require_lunar
from catalog.db.boxes import box_outline
from catalog.db.geoparquet import geo_metadata, point_bbox, point_wkb
from catalog.db.validate import check_table
from onboard.tile_schema import (GEOPARQUET_VERSION, LUNARNAV_METADATA_KEY, MANIFEST_NAME, SCHEMA_VERSION,
                                 TILE_SCHEMA, tile_id_for_index)

log = logging.getLogger(__name__)

REQUIRED_COLUMNS = ("x_m", "y_m", "diameter_m")


@dataclass(frozen=True)
class CatalogConfig:
    """How a catalog is tiled and what fills columns a detector did not provide.

    tile_size_m: side of the square tiles, metres in the site CRS (500).
    compression / compression_level: Parquet codec ("zstd") and its level (3).
    default_sigma_frac: 1-sigma position and diameter error as a fraction of D when absent (0.1).
    default_confidence: confidence when absent (1.0).
    """

    tile_size_m: float = 500.0
    compression: str = "zstd"
    compression_level: int = 3
    default_sigma_frac: float = 0.1
    default_confidence: float = 1.0

    def __post_init__(self) -> None:
        if not self.tile_size_m > 0 or not self.default_sigma_frac > 0:
            raise ValueError(f"CatalogConfig: tile_size_m and default_sigma_frac must be > 0, got {self}")


def crater_ids(x_m: np.ndarray, y_m: np.ndarray, diameter_m: np.ndarray) -> np.ndarray:
    """Stable 63-bit crater ids: a splitmix64 hash of the centre and diameter quantised to 1 cm.

    The same crater measured the same way gets the same id in every rebuild, independent of row
    order, tiling or the number of workers.
    """
    def mix(h: np.ndarray) -> np.ndarray:
        h = (h ^ (h >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        h = (h ^ (h >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        return h ^ (h >> np.uint64(31))

    h = np.full(len(x_m), 0x9E3779B97F4A7C15, dtype=np.uint64)
    with np.errstate(over="ignore"):
        for values in (x_m, y_m, diameter_m):
            quantised = np.round(np.asarray(values, float) * 100.0).astype(np.int64).view(np.uint64)
            h = mix(h ^ quantised)
    return (h & np.uint64(0x7FFFFFFFFFFFFFFF)).astype(np.int64)


def _column(craters: pd.DataFrame, name: str, default: np.ndarray | float | str) -> np.ndarray:
    if name in craters:
        return craters[name].to_numpy()
    return np.broadcast_to(np.asarray(default), len(craters))


def to_catalog_table(craters: pd.DataFrame, site_crs: CRS, config: CatalogConfig = CatalogConfig()) -> pa.Table:
    """Normalise a crater DataFrame (metres in ``site_crs``) into the tile schema, tile_id included.

    Needs ``x_m``, ``y_m``, ``diameter_m``; optional ``depth_m``, ``sigma_xy_m``, ``sigma_diameter_m``,
    ``sigma_depth_m``, ``confidence``, ``detector``, ``source`` get the defaults of ``config``.
    Rows are sorted by crater id so equal inputs give byte-identical tiles.
    """
    missing = [c for c in REQUIRED_COLUMNS if c not in craters]
    if missing:
        raise ValueError(f"craters: missing required columns {missing}")
    x = craters["x_m"].to_numpy(float)
    y = craters["y_m"].to_numpy(float)
    diameter = craters["diameter_m"].to_numpy(float)
    if not (np.isfinite(x).all() and np.isfinite(y).all() and (diameter > 0).all()):
        raise ValueError("craters: x_m/y_m must be finite and diameter_m > 0")
    lon, lat = map_to_lonlat(site_crs, x, y)
    ix = np.floor(x / config.tile_size_m).astype(int)
    iy = np.floor(y / config.tile_size_m).astype(int)
    columns: dict[str, Any] = {
        "crater_id": crater_ids(x, y, diameter),
        "x_m": x, "y_m": y, "lon_deg": lon, "lat_deg": lat,
        "diameter_m": diameter,
        "depth_m": _column(craters, "depth_m", np.nan),
        "sigma_xy_m": _column(craters, "sigma_xy_m", config.default_sigma_frac * diameter),
        "sigma_diameter_m": _column(craters, "sigma_diameter_m", config.default_sigma_frac * diameter),
        "sigma_depth_m": _column(craters, "sigma_depth_m", np.nan),
        "confidence": _column(craters, "confidence", config.default_confidence),
        "detector": _column(craters, "detector", "unknown").astype(str),
        "source": _column(craters, "source", "unknown").astype(str),
        "tile_id": np.array([tile_id_for_index(i, j) for i, j in zip(ix, iy)], dtype=object),
    }
    arrays = [pa.array(np.asarray(columns[f.name]), type=f.type) for f in TILE_SCHEMA
              if f.name not in ("geometry", "bbox")]
    arrays += [point_wkb(lon, lat), point_bbox(lon, lat)]
    table = pa.Table.from_arrays(arrays, schema=TILE_SCHEMA)
    return table.take(pa.array(np.argsort(columns["crater_id"], kind="stable")))


def _tile_lonlat_bounds(site_crs: CRS, bounds: tuple[float, float, float, float]) -> list[float]:
    """Lon/lat box of a map-frame square, from points along its edges (degrees)."""
    lon, lat = map_to_lonlat(site_crs, *box_outline(bounds, per_side=8))
    return [float(lon.min()), float(lat.min()), float(lon.max()), float(lat.max())]


def _grid_cells(extent_m: tuple[float, float, float, float], size: float) -> set[tuple[int, int]]:
    ix0, iy0 = int(np.floor(extent_m[0] / size)), int(np.floor(extent_m[1] / size))
    ix1, iy1 = int(np.ceil(extent_m[2] / size)), int(np.ceil(extent_m[3] / size))
    return {(i, j) for i in range(ix0, max(ix1, ix0 + 1)) for j in range(iy0, max(iy1, iy0 + 1))}


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def write_catalog(craters: pd.DataFrame, out_dir: str | Path, site_crs: CRS,
                  extent_m: tuple[float, float, float, float] | None = None,
                  config: CatalogConfig = CatalogConfig()) -> dict[str, Any]:
    """Write ``craters`` (metres in ``site_crs``) as a tiled catalog in the empty or new ``out_dir``.

    ``extent_m`` = (xmin, ymin, xmax, ymax) of the mapped area: every tile overlapping it is written,
    empty ones included, so "no craters here" differs from "not mapped". Returns the manifest dict
    (also written, last and atomically, to ``out_dir/manifest.json``).
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and any(out_dir.iterdir()):
        raise ValueError(f"{out_dir}: catalog output directory is not empty")
    site_crs = require_lunar(site_crs, "site_crs")
    geographic = site_crs.geodetic_crs
    table = to_catalog_table(craters, site_crs, config)
    size = config.tile_size_m
    tile_ids = table.column("tile_id").to_numpy(zero_copy_only=False)
    cells = _grid_cells(extent_m, size) if extent_m is not None else set()
    x, y = table.column("x_m").to_numpy(), table.column("y_m").to_numpy()
    cells |= set(zip(np.floor(x / size).astype(int).tolist(), np.floor(y / size).astype(int).tolist()))

    entries = []
    for ix, iy in sorted(cells, key=lambda c: (c[1], c[0])):
        tile_id = tile_id_for_index(ix, iy)
        bounds = (ix * size, iy * size, (ix + 1) * size, (iy + 1) * size)
        tile = table.filter(pa.array(tile_ids == tile_id))
        check_table(tile, f"tile {tile_id}", bounds)
        lon, lat = tile.column("lon_deg").to_numpy(), tile.column("lat_deg").to_numpy()
        meta = {b"geo": json.dumps(geo_metadata(geographic, lon, lat)).encode(),
                LUNARNAV_METADATA_KEY: json.dumps({"schema_version": SCHEMA_VERSION, "tile_id": tile_id,
                                                   "bounds_m": list(bounds)}).encode()}
        rel = f"tile_id={tile_id}/part-0.parquet"
        with atomic_path(out_dir / rel) as tmp:
            pq.write_table(tile.replace_schema_metadata(meta), tmp, compression=config.compression,
                           compression_level=config.compression_level)
        entries.append({"tile_id": tile_id, "path": rel, "bounds_m": list(bounds),
                        "lonlat_bounds": _tile_lonlat_bounds(site_crs, bounds), "n_craters": tile.num_rows,
                        "sha256": _sha256(out_dir / rel)})
    log.info("wrote %d craters in %d tiles to %s", table.num_rows, len(entries), out_dir)

    all_bounds = np.array([e["bounds_m"] for e in entries]) if entries else np.zeros((1, 4))
    lonlat = np.array([e["lonlat_bounds"] for e in entries]) if entries else np.zeros((1, 4))
    manifest = {
        "schema_version": SCHEMA_VERSION,
        "geoparquet_version": GEOPARQUET_VERSION,
        "crs": site_crs.to_json_dict(),
        "geographic_crs": geographic.to_json_dict(),
        "tile_size_m": size,
        "bounds_m": [*all_bounds[:, :2].min(axis=0).tolist(), *all_bounds[:, 2:].max(axis=0).tolist()],
        "lonlat_bounds": [*lonlat[:, :2].min(axis=0).tolist(), *lonlat[:, 2:].max(axis=0).tolist()],
        "n_craters": table.num_rows,
        "columns": TILE_SCHEMA.names,
        "content_sha256": hashlib.sha256("".join(e["sha256"] for e in entries).encode()).hexdigest(),
        "tiles": entries,
    }
    write_text_atomic(out_dir / MANIFEST_NAME, json.dumps(manifest, indent=1))
    return manifest
