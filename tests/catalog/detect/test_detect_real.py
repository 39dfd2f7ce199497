"""Real data (../shared/data): LOLA LDEM_4 grid handling and detection, a NAC tile through the CLI."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from catalog.__main__ import main
from catalog.detect.grid import PixelGrid
from catalog.detect.raster_io import read_raster


def test_lola_grid_is_global_equirectangular(shared_data):
    dem = read_raster(shared_data / "lola" / "LDEM_4.LBL")
    assert dem.data.shape == (720, 1440) and np.nanmax(dem.data) > 5000  # DN * 0.5 m applied
    grid = PixelGrid.build(dem.data.shape, transform=dem.transform, crs=dem.crs)
    assert grid.wraps
    assert grid.resolution_m == pytest.approx(7580.8, rel=1e-3)
    assert grid.x_scale[360] == pytest.approx(1.0, abs=1e-3) and grid.x_scale[120] == pytest.approx(0.5, abs=0.01)
    lon, lat = grid.to_lonlat(np.array([0.0]), np.array([359.5]))
    assert lon[0] == pytest.approx(0.125, abs=1e-3) and lat[0] == pytest.approx(0.0, abs=1e-3)


@pytest.mark.slow
def test_lola_cli_finds_head_craters(shared_data, tmp_path, capsys):
    out = tmp_path / "lola.parquet"
    assert main(["detect", "--dem", str(shared_data / "lola" / "LDEM_4.LBL"), "--method", "classical",
                 "--out", str(out)]) == 0
    table = pd.read_parquet(out)
    head = pd.read_csv(shared_data / "lola" / "head2010_craters_east.csv")
    big = head[(head["diameter_km"] >= 100) & (head["lat_deg"].abs() <= 60)]
    lon = table["lon_deg"] % 360
    found = 0
    for _, c in big.iterrows():  # a detection within 0.25 D of the centre and 25 % of the diameter
        dx = np.radians((lon - c["lon_deg"] + 180) % 360 - 180) * np.cos(np.radians(c["lat_deg"]))
        dist_km = 1737.4 * np.hypot(dx, np.radians(table["lat_deg"] - c["lat_deg"]))
        ok = (dist_km <= 0.25 * c["diameter_km"]) & ((table["diameter_m"] / 1000 - c["diameter_km"]).abs()
                                                     <= 0.25 * c["diameter_km"])
        found += bool(ok.any())
    assert found / len(big) >= 0.3  # measured 0.35 (Head D >= 100 km, |lat| <= 60)


def test_nac_tile_through_cli(shared_data, tmp_path, capsys):
    tile = sorted((shared_data / "lro_nac_ce4" / "train").glob("*.png"))[0]
    out = tmp_path / "nac.parquet"
    assert main(["detect", "--image", str(tile), "--resolution", "0.5", "--method", "classical",
                 "--out", str(out)]) == 0
    table = pd.read_parquet(out)
    assert len(table) > 50 and (table["detector"] == "shadow").all()
    assert table["diameter_m"].between(2.0, 400.0).all()
