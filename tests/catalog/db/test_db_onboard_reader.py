"""onboard.tiles: reading only the needed tiles, errors naming the file, missing tiles, speed."""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from catalog.db import write_catalog
from onboard.tiles import TileCatalog, read_craters


def _first_tile(catalog_dir: Path) -> Path:
    entry = TileCatalog(catalog_dir).tiles[0]
    return catalog_dir / entry.path


def test_bbox_returns_exactly_the_craters_inside(catalog_dir, craters):
    bbox = (-120.0, -80.0, 260.0, 140.0)
    got = read_craters(catalog_dir, bbox)
    inside = craters[craters.x_m.between(bbox[0], bbox[2]) & craters.y_m.between(bbox[1], bbox[3])]
    assert set(got) == {"x", "y", "diameter", "depth", "sigma", "ids"}
    assert len(got["x"]) == len(inside) > 0
    order = np.argsort(got["x"])
    np.testing.assert_allclose(got["x"][order], np.sort(inside.x_m.to_numpy()))
    assert np.all(got["sigma"] > 0) and got["ids"].dtype == np.int64


def test_only_intersecting_tiles_are_opened(catalog_dir):
    catalog = TileCatalog(catalog_dir)
    target = catalog.tile_at(100.0, 100.0)
    for other in catalog.tiles:
        if other.tile_id != target.tile_id:
            (catalog_dir / other.path).write_bytes(b"garbage")  # would raise if opened
    got = read_craters(catalog_dir, (50.0, 50.0, 400.0, 400.0))
    assert len(got["x"]) > 0
    assert [t.tile_id for t in catalog.tiles_for_bbox((50.0, 50.0, 400.0, 400.0))] == [target.tile_id]


def test_missing_tile_reads_as_empty(catalog_dir):
    catalog = TileCatalog(catalog_dir)
    path = catalog_dir / catalog.tile_at(-100.0, -100.0).path
    path.unlink()
    got = read_craters(catalog_dir, (-400.0, -400.0, -10.0, -10.0))
    assert len(got["x"]) == 0 and got["diameter"].dtype == np.float32
    assert catalog.missing_tiles() == [catalog.tile_at(-100.0, -100.0).tile_id]
    assert len(read_craters(catalog_dir, (10.0, 10.0, 400.0, 400.0))["x"]) > 0


def test_outside_the_catalog_is_empty(catalog_dir):
    assert len(read_craters(catalog_dir, (5000.0, 5000.0, 6000.0, 6000.0))["ids"]) == 0


@pytest.mark.parametrize("damage", ["garbage", "truncated"])
def test_corrupt_tile_names_the_file(catalog_dir, damage):
    path = _first_tile(catalog_dir)
    data = path.read_bytes()
    path.write_bytes(b"not parquet at all" if damage == "garbage" else data[: len(data) // 2])
    with pytest.raises(ValueError, match=str(path.name)) as info:
        read_craters(catalog_dir)
    assert str(path) in str(info.value)


def test_schema_mismatch_names_the_file(catalog_dir):
    path = _first_tile(catalog_dir)
    table = pq.read_table(path)
    meta = dict(table.schema.metadata)
    meta[b"lunarnav"] = json.dumps({"schema_version": "0.0.1"}).encode()
    pq.write_table(table.replace_schema_metadata(meta), path)
    with pytest.raises(ValueError, match="schema_version"):
        read_craters(catalog_dir)
    pq.write_table(table.drop_columns(["sigma_xy_m"]), path)
    with pytest.raises(ValueError, match="sigma_xy_m"):
        read_craters(catalog_dir)


def test_manifest_count_mismatch_and_bad_bbox(catalog_dir):
    manifest_path = catalog_dir / "manifest.json"
    manifest = json.loads(manifest_path.read_text())
    manifest["tiles"][0]["n_craters"] += 1
    manifest_path.write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="manifest says"):
        read_craters(catalog_dir)
    with pytest.raises(ValueError, match="bbox"):
        read_craters(catalog_dir, (1.0, 2.0, 0.0, 3.0))
    with pytest.raises(FileNotFoundError, match="manifest"):
        read_craters(catalog_dir / "nope")


def test_500m_tile_of_10k_craters_reads_within_10ms(tmp_path, crs, make_craters):
    craters = make_craters(10_000, seed=1, half_size_m=1.0)
    craters["x_m"] = craters.x_m * 249.0 + 250.0  # all inside tile x+0000_y+0000
    craters["y_m"] = craters.y_m * 249.0 + 250.0
    write_catalog(craters, tmp_path / "cat", crs)
    bbox = (0.0, 0.0, 500.0, 500.0)
    assert len(read_craters(tmp_path / "cat", bbox)["x"]) == 10_000
    times = []
    for _ in range(15):
        t0 = time.perf_counter()
        read_craters(tmp_path / "cat", bbox)
        times.append(time.perf_counter() - t0)
    assert min(times) < 0.010, f"best of 15 reads took {min(times) * 1e3:.1f} ms"


def test_crater_map_loads_a_catalog(catalog_dir, craters):
    crater_map = pytest.importorskip("onboard.crater_map")
    cmap = crater_map.CraterMap.from_parquet(catalog_dir, bbox=(-200.0, -200.0, 200.0, 200.0))
    inside = craters.x_m.between(-200, 200) & craters.y_m.between(-200, 200)
    assert len(cmap) == int(inside.sum())
