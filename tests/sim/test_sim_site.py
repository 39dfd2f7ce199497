"""Orbital products, the site directory layout, the traverse and the CLI."""
from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
import rasterio
from scipy.spatial.transform import Rotation

from catalog.crs import is_lunar
from sim.__main__ import main
from sim.descent import DescentConfig
from sim.orbital import nac_image, orbital_dtm, orbital_image
from sim.rover import StereoConfig
from sim.site import SiteConfig, load_terrain, make_site
from sim.traverse import TraverseConfig, write_traverse


def test_nac_image_sensor_model():
    radiance = np.tile(np.linspace(0.0, 0.2, 256, dtype=np.float32), (64, 1))
    a, b = nac_image(radiance, seed=4), nac_image(radiance, seed=4)
    np.testing.assert_array_equal(a, b)
    assert a.dtype == np.uint8 and a.max() <= 255 and a[:, -8:].mean() > 200
    assert nac_image(radiance, seed=4, bits=12).dtype == np.uint16
    assert not np.array_equal(a, nac_image(radiance, seed=5))          # noise depends on the seed
    with pytest.raises(ValueError, match="bits"):
        nac_image(radiance, seed=0, bits=0)


def test_orbital_products_grid(small_terrain):
    image, transform = orbital_image(small_terrain, 1.0, 135.0, 60.0, seed=0)
    assert image.shape == (200, 200) and transform.a == 1.0 and transform.c == small_terrain.x_west_m
    dtm, t2 = orbital_dtm(small_terrain, 2.0, seed=0, noise_m=0.3)
    assert dtm.shape == (100, 100) and t2.a == 2.0
    coarse_truth = small_terrain.height.reshape(100, 4, 100, 4).mean(axis=(1, 3))
    assert np.std(dtm - coarse_truth) < 0.6
    with pytest.raises(ValueError, match="finer"):
        orbital_image(small_terrain, 0.1, 135.0, 60.0, seed=0)


@pytest.fixture(scope="module")
def site_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("site")
    config = SiteConfig(size_m=150.0, res_m=0.5, seed=2, sun_azimuth_deg=100.0, sun_incidence_deg=65.0,
                        descent=DescentConfig(n_frames=3, width_px=256, height_px=256))
    make_site(out, config)
    return out


def test_site_layout_and_georeferencing(site_dir):
    meta = json.loads((site_dir / "site.json").read_text())
    assert meta["size_m"] == 150.0 and meta["sun"]["incidence_deg"] == 65.0
    for rel in ("truth/dem.tif", "truth/craters.parquet", "orbital/nac.tif", "orbital/nac_coarse.tif",
                "orbital/dtm.tif", "descent/cameras.json", "descent/frame_0000.png", "descent/frame_0002.png"):
        assert (site_dir / rel).is_file(), rel
    with rasterio.open(site_dir / "orbital" / "nac.tif") as src:
        assert src.res == (0.5, 0.5) and is_lunar(src.crs.to_wkt())
        assert float(src.tags()["SUN_AZIMUTH_DEG"]) == 100.0 and float(src.tags()["SUN_INCIDENCE_DEG"]) == 65.0
        assert src.bounds.left == -75.0 and src.bounds.top == 75.0
    with rasterio.open(site_dir / "orbital" / "dtm.tif") as src:
        assert src.res == (2.0, 2.0)
    craters = pd.read_parquet(site_dir / "truth" / "craters.parquet")
    assert {"crater_id", "x_m", "y_m", "diameter_m", "depth_m", "rim_height_m", "degradation"} <= set(craters)
    terrain = load_terrain(site_dir)
    assert terrain.height.shape == (300, 300) and len(terrain.craters) == len(craters)


def test_cameras_json_geometry(site_dir):
    cams = json.loads((site_dir / "descent" / "cameras.json").read_text())
    intr = cams["intrinsics"]
    assert {"fx", "fy", "cx", "cy", "width", "height"} <= set(intr)
    frames = cams["frames"]
    assert [f["name"] for f in frames] == ["frame_0000.png", "frame_0001.png", "frame_0002.png"]
    alts = [f["altitude_m"] for f in frames]
    assert alts[0] > alts[-1] == pytest.approx(100.0)
    # starts at the altitude whose footprint fits the 150 m site
    assert 2 * alts[0] * np.tan(np.radians(22.5)) <= 150.0
    for f in frames:
        w, x, y, z = f["q_world_to_cam"]
        down_in_cam = Rotation.from_quat([x, y, z, w]).apply([0.0, 0.0, -1.0])
        assert down_in_cam[2] > 0.99                   # nadir looking: map down is the optical axis


def test_traverse_outputs(site_dir, tmp_path):
    poses = write_traverse(site_dir, tmp_path, TraverseConfig(steps=2, step_m=1.0), sensors=("lidar",), seed=1)
    assert len(poses) == 3
    step = np.hypot(np.diff(poses.x_m), np.diff(poses.y_m))
    np.testing.assert_allclose(step, 1.0, atol=1e-9)
    assert not np.allclose(poses.odom_x_m[1:], poses.x_m[1:])        # odometry is noisy
    scan = np.load(tmp_path / "lidar" / "scan_0001.npz")
    assert scan["points"].shape[1] == 3 and len(scan["points"]) > 1000
    assert (tmp_path / "poses.parquet").is_file() and (tmp_path / "calib.json").is_file()


def test_look_around_traverse_records_each_frames_pan(site_dir, tmp_path):
    config = TraverseConfig(steps=3, step_m=1.0, stereo=StereoConfig(width_px=96, height_px=72),
                            stereo_pan_deg=(-30.0, 30.0))
    write_traverse(site_dir, tmp_path, config, sensors=("stereo",), seed=2)
    calib = json.loads((tmp_path / "calib.json").read_text())
    assert [f["pan_deg"] for f in calib["stereo_frames"]] == [-30.0, 30.0, -30.0, 30.0]
    assert calib["stereo"] == calib["stereo_frames"][0]
    with pytest.raises(ValueError, match="stereo_pan_deg"):
        TraverseConfig(stereo_pan_deg=())


def test_cli_rejects_bad_input(tmp_path, capsys):
    assert main(["site", "--out", str(tmp_path / "a"), "--sun-inc", "90"]) == 2
    assert "sun_incidence_deg" in capsys.readouterr().err
    assert main(["site", "--out", str(tmp_path / "b"), "--size-m", "-10"]) == 2
    assert main(["site", "--out", str(tmp_path / "c"), "--size-m", "20000", "--res-m", "0.05"]) == 2
    assert main(["traverse", "--site", str(tmp_path / "missing"), "--out", str(tmp_path / "t")]) == 2
    assert not (tmp_path / "a").exists()               # rejected before any work
