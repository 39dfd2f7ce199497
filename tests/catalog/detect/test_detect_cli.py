"""``python -m catalog detect`` end to end: GeoTIFF, PNG, DEM-only, and bad inputs (one-line errors, no partial
files)."""
from __future__ import annotations

import cv2
import numpy as np
import pandas as pd
import pytest
import rasterio
from rasterio.transform import from_origin

from catalog.__main__ import main
from catalog.crs import site_crs
from catalog.detect import OUTPUT_COLUMNS
from catalog.detect.cnn import DEFAULT_WEIGHTS
from catalog.detect.eval_terrain import render_shaded, sensor_image

CRS = site_crs(177.6, -45.4)


def _write_tif(path, array, tags=None, crs=CRS):
    with rasterio.open(path, "w", driver="GTiff", width=array.shape[1], height=array.shape[0], count=1,
                       dtype=array.dtype, crs=crs.to_wkt() if crs else None,
                       transform=from_origin(-128.0, 128.0, 0.5, 0.5)) as ds:
        ds.write(array, 1)
        if tags:
            ds.update_tags(**tags)


@pytest.fixture(scope="module")
def scene(small_tile, tmp_path_factory):
    folder = tmp_path_factory.mktemp("cli")
    image = sensor_image(render_shaded(small_tile.height, small_tile.res_m, 120.0, 70.0), seed=2)
    _write_tif(folder / "nac.tif", image, {"SUN_AZIMUTH_DEG": 120, "SUN_INCIDENCE_DEG": 70})
    _write_tif(folder / "dtm.tif", small_tile.height)
    cv2.imwrite(str(folder / "nac.png"), image)
    return folder


def _run(capsys, *argv) -> tuple[int, str]:
    code = main(["detect", *map(str, argv)])
    return code, capsys.readouterr().err


def test_geotiff_image_and_dem(scene, capsys):
    out = scene / "out.parquet"
    code, _ = _run(capsys, "--image", scene / "nac.tif", "--dem", scene / "dtm.tif", "--method", "classical",
                   "--out", out)
    assert code == 0
    table = pd.read_parquet(out)
    assert list(table.columns) == OUTPUT_COLUMNS + ["lon_deg", "lat_deg"]
    assert len(table) > 50 and table["depth_m"].notna().mean() > 0.9
    assert table["detector"].str.contains("dem").any() and table["detector"].str.contains("shadow").any()
    assert table["lat_deg"].between(-45.41, -45.39).all()
    # map frame: x east from the transform (west edge -128 m), pixel centres
    row = table.iloc[0]
    assert row["x_m"] == pytest.approx(-128.0 + (row["image_col_px"] + 0.5) * 0.5)


def test_png_needs_resolution_and_dem_only(scene, capsys):
    out = scene / "png.parquet"
    code, err = _run(capsys, "--image", scene / "nac.png", "--out", out)
    assert code == 2 and err.count("\n") == 1 and "--resolution" in err and not out.exists()
    code, _ = _run(capsys, "--image", scene / "nac.png", "--resolution", 0.5, "--method", "classical", "--out", out)
    assert code == 0 and "lon_deg" not in pd.read_parquet(out).columns
    code, _ = _run(capsys, "--dem", scene / "dtm.tif", "--method", "classical", "--out", scene / "dem.parquet")
    assert code == 0 and (pd.read_parquet(scene / "dem.parquet")["detector"] == "dem").all()


def test_bad_inputs(scene, tmp_path, capsys):
    (tmp_path / "empty.png").write_bytes(b"")
    (tmp_path / "junk.png").write_bytes(b"not an image at all")
    _write_tif(tmp_path / "nan.tif", np.full((64, 64), np.nan, np.float32))
    cv2.imwrite(str(tmp_path / "blank.png"), np.full((64, 64), 128, np.uint8))
    cases = [
        ("--image", tmp_path / "empty.png", "--resolution", 0.5),
        ("--image", tmp_path / "junk.png", "--resolution", 0.5),
        ("--image", tmp_path / "missing.png", "--resolution", 0.5),
        ("--dem", tmp_path / "nan.tif"),
        ("--image", scene / "nac.tif", "--resolution", 2.0),   # disagrees with the GeoTIFF
        ("--image", scene / "nac.png", "--resolution", -1),
        ("--image", tmp_path / "blank.png", "--resolution", 0.5),       # readable, but no contrast at all
    ]
    for args in cases:
        out = tmp_path / "bad.parquet"
        code, err = _run(capsys, *args, "--out", out)
        assert code == 2, args
        assert err.startswith("error: ") and err.count("\n") == 1, err
        assert str(args[1]) in err or "--resolution" in err, err          # names the file or the option
        assert not out.exists() and not list(tmp_path.glob(".bad.parquet*"))


def test_no_craters_gives_empty_valid_parquet(tmp_path, capsys):
    rng = np.random.default_rng(0)
    flat = (120 + rng.normal(0, 1.0, (256, 256))).astype(np.uint8)
    _write_tif(tmp_path / "flat.tif", flat)
    code, _ = _run(capsys, "--image", tmp_path / "flat.tif", "--method", "classical", "--out", tmp_path / "o.parquet")
    assert code == 0
    table = pd.read_parquet(tmp_path / "o.parquet")
    assert len(table) == 0 and list(table.columns) == OUTPUT_COLUMNS + ["lon_deg", "lat_deg"]


def test_cnn_method_without_weights_is_a_clear_error(scene, capsys, monkeypatch):
    from catalog.detect import pipeline
    monkeypatch.setattr(pipeline, "load_cnn", lambda weights=None, threads=None, label_style="nac": (None, "w.pt: CNN weights not found"))
    code, err = _run(capsys, "--image", scene / "nac.tif", "--method", "cnn", "--out", scene / "cnn.parquet")
    assert code == 2 and "method: 'cnn' is unavailable (w.pt: CNN weights not found)" in err
    assert err.startswith(f"error: {scene / 'nac.tif'}: ")
    assert not (scene / "cnn.parquet").exists()
    code, _ = _run(capsys, "--image", scene / "nac.tif", "--method", "fused", "--out", scene / "fused.parquet")
    assert code == 0 and len(pd.read_parquet(scene / "fused.parquet")) > 0  # classical fallback


@pytest.mark.skipif(not DEFAULT_WEIGHTS.is_file(), reason="no committed CNN weights (run `make train`)")
def test_label_style_reaches_the_cnn(scene, capsys):
    tables = {}
    for style in ("nac", "visible"):
        out = scene / f"style_{style}.parquet"
        code, _ = _run(capsys, "--image", scene / "nac.tif", "--method", "cnn", "--label-style", style, "--out", out)
        assert code == 0
        tables[style] = pd.read_parquet(out)
        assert list(tables[style].columns) == OUTPUT_COLUMNS + ["lon_deg", "lat_deg"] and len(tables[style]) > 0
    assert not np.array_equal(tables["nac"]["confidence"].to_numpy(), tables["visible"]["confidence"].to_numpy())
    with pytest.raises(SystemExit):
        _run(capsys, "--image", scene / "nac.tif", "--label-style", "sharp", "--out", scene / "x.parquet")
