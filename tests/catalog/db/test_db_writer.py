"""catalog.db writer and validator: manifest contents, stable ids, GeoParquet 1.1 metadata, bad input."""
from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import numpy as np
import pandas as pd
import pyarrow.parquet as pq
import pytest

from catalog.db import read_catalog, validate_catalog, write_catalog
from catalog.db.validate import read_geo_metadata
from catalog.db.writer import crater_ids
from onboard.tiles import TileCatalog

GEOPARQUET_SCHEMA = Path(__file__).resolve().parents[2] / "fixtures" / "geoparquet-1.1.0.schema.json"


def test_manifest_lists_every_tile_of_the_extent(catalog_dir, craters):
    manifest = json.loads((catalog_dir / "manifest.json").read_text())
    assert manifest["schema_version"] == "1.0.0" and manifest["tile_size_m"] == 500.0
    assert manifest["crs"]["type"] == "ProjectedCRS"
    assert len(manifest["tiles"]) == 4 and manifest["n_craters"] == len(craters)
    assert sum(t["n_craters"] for t in manifest["tiles"]) == len(craters)
    for tile in manifest["tiles"]:
        assert (catalog_dir / tile["path"]).is_file() and tile["path"].startswith("tile_id=")
        lon0, lat0, lon1, lat1 = tile["lonlat_bounds"]
        assert 177.0 < lon0 < lon1 < 178.2 and -46.0 < lat0 < lat1 < -45.0
    assert validate_catalog(catalog_dir) == {"n_tiles": 4, "n_craters": len(craters), "missing": []}


def test_empty_tiles_are_written(tmp_path, craters, crs):
    few = craters[(craters.x_m > 0) & (craters.y_m > 0)]
    manifest = write_catalog(few, tmp_path / "c", crs, extent_m=(-500.0, -500.0, 500.0, 500.0))
    counts = sorted(t["n_craters"] for t in manifest["tiles"])
    assert counts == [0, 0, 0, len(few)]
    assert len(TileCatalog(tmp_path / "c").read((-499.0, -499.0, -1.0, -1.0))["x"]) == 0


def test_round_trip_keeps_values(catalog_dir, craters):
    back = read_catalog(catalog_dir).sort_values("x_m").reset_index(drop=True)
    ref = craters.sort_values("x_m").reset_index(drop=True)
    np.testing.assert_allclose(back.x_m, ref.x_m)
    np.testing.assert_allclose(back.diameter_m, ref.diameter_m, rtol=1e-6)
    np.testing.assert_allclose(back.depth_m, ref.depth_m, rtol=1e-6)
    assert (back.detector == ref.detector).all() and back.crater_id.is_unique
    assert np.isnan(back.sigma_depth_m).all() and np.allclose(back.sigma_xy_m, 0.1 * back.diameter_m, rtol=1e-6)


def test_ids_are_stable_and_tiles_byte_identical(tmp_path, craters, crs):
    ids = crater_ids(craters.x_m.to_numpy(), craters.y_m.to_numpy(), craters.diameter_m.to_numpy())
    perm = np.random.default_rng(3).permutation(len(craters))
    shuffled = craters.iloc[perm]
    ids_shuffled = crater_ids(shuffled.x_m.to_numpy(), shuffled.y_m.to_numpy(), shuffled.diameter_m.to_numpy())
    np.testing.assert_array_equal(ids[perm], ids_shuffled)
    a = write_catalog(craters, tmp_path / "a", crs)
    b = write_catalog(shuffled, tmp_path / "b", crs)
    assert a["content_sha256"] == b["content_sha256"]


def test_geo_metadata_validates_against_geoparquet_1_1_schema(catalog_dir):
    schema = json.loads(GEOPARQUET_SCHEMA.read_text())
    for entry in TileCatalog(catalog_dir).tiles:
        path = catalog_dir / entry.path
        geo = read_geo_metadata(path)
        jsonschema.validate(geo, schema)
        column = geo["columns"][geo["primary_column"]]
        assert column["crs"]["name"].startswith("Moon (2015)")
        assert column["covering"]["bbox"]["xmin"] == ["bbox", "xmin"]
        table = pq.read_table(path, columns=["lon_deg", "lat_deg"])
        assert column["bbox"] == pytest.approx([min(table["lon_deg"].to_numpy()), min(table["lat_deg"].to_numpy()),
                                                max(table["lon_deg"].to_numpy()), max(table["lat_deg"].to_numpy())])
        assert pq.ParquetFile(path).metadata.row_group(0).column(0).compression == "ZSTD"


def test_schema_fixture_rejects_bad_metadata():
    schema = json.loads(GEOPARQUET_SCHEMA.read_text())
    bad = {"version": "1.1.0", "primary_column": "geometry",
           "columns": {"geometry": {"encoding": "WKT", "geometry_types": ["Point"]}}}
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(bad, schema)


@pytest.mark.parametrize("column,value,message", [
    ("diameter_m", -1.0, "diameter_m"), ("x_m", np.nan, "finite"), ("confidence", 1.5, "confidence")])
def test_bad_values_are_rejected_on_write(tmp_path, craters, crs, column, value, message):
    bad = craters.copy()
    bad.loc[5, column] = value
    with pytest.raises(ValueError, match=message):
        write_catalog(bad, tmp_path / "c", crs)
    assert not (tmp_path / "c" / "manifest.json").exists()


def test_bad_arguments(tmp_path, catalog_dir, craters, crs):
    with pytest.raises(ValueError, match="not empty"):
        write_catalog(craters, catalog_dir, crs)
    with pytest.raises(ValueError, match="missing required columns"):
        write_catalog(pd.DataFrame({"x_m": [0.0]}), tmp_path / "c", crs)
    with pytest.raises(ValueError, match="not lunar"):
        write_catalog(craters, tmp_path / "d", "EPSG:4326")


def test_validator_detects_tampering(catalog_dir):
    path = catalog_dir / TileCatalog(catalog_dir).tiles[1].path
    table = pq.read_table(path)
    pq.write_table(table, path, compression="snappy")  # same rows, different bytes
    with pytest.raises(ValueError, match="content hash"):
        validate_catalog(catalog_dir)
