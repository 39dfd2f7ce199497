"""The catalog reads in the tools planetary mappers use: geopandas and DuckDB."""
from __future__ import annotations

import duckdb
import geopandas as gpd
import numpy as np
import pyproj
import shapely

from onboard.tiles import TileCatalog


def test_geopandas_reads_a_tile_with_the_lunar_crs(catalog_dir):
    entry = TileCatalog(catalog_dir).tiles[0]
    frame = gpd.read_parquet(catalog_dir / entry.path)
    assert len(frame) == entry.n_craters > 0
    assert frame.crs.equals(pyproj.CRS("IAU_2015:30100"))
    np.testing.assert_allclose(frame.geometry.x, frame.lon_deg)
    np.testing.assert_allclose(frame.geometry.y, frame.lat_deg)


def test_duckdb_queries_the_hive_partitioned_catalog(catalog_dir, craters):
    con = duckdb.connect()
    pattern = str(catalog_dir / "*" / "*.parquet")
    n, n_tiles = con.execute(
        f"SELECT count(*), count(DISTINCT tile_id) FROM read_parquet('{pattern}', hive_partitioning = true)").fetchone()
    assert (n, n_tiles) == (len(craters), 4)
    rows = con.execute(
        f"SELECT lon_deg, lat_deg, geometry FROM read_parquet('{pattern}') "
        f"WHERE bbox.xmin > 177.6 AND bbox.ymax < -45.5").fetchall()
    assert 0 < len(rows) < len(craters)
    points = shapely.from_wkb([bytes(r[2]) for r in rows])
    np.testing.assert_allclose(shapely.get_x(points), [r[0] for r in rows])
    assert all(r[0] > 177.6 and r[1] < -45.5 for r in rows)
