"""Rover lidar and stereo: geometry against analytic flat-ground answers, determinism, speed sanity."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from onboard.geometry import Pose, rover_to_map
from sim.rover import LIDAR_MODELS, LidarConfig, StereoConfig, lidar_scan, stereo_pair
from sim.terrain import add_crater, make_terrain


def test_lidar_on_flat_ground(flat_terrain):
    config = LidarConfig(range_noise_m=0.0)
    pts = lidar_scan(flat_terrain, Pose(0.0, 0.0, 0.3), config, seed=0)
    assert pts.dtype == np.float32 and pts.shape[1] == 3
    np.testing.assert_allclose(pts[:, 2], 0.0, atol=1e-3)                # every return is on the ground
    rng = np.hypot(pts[:, 0], pts[:, 1])
    elev = np.degrees(np.arctan2(pts[:, 2] - config.mount_height_m, rng))
    below = config.elevations_rad[config.elevations_rad < 0]
    half_size_m = 50.0  # beams reaching the ground inside the 100 m fixture
    hits = np.degrees(below) < -np.degrees(np.arctan(config.mount_height_m / half_size_m))
    assert np.unique(np.round(elev, 1)).size == np.sum(hits)
    # the lowest beam hits at h / tan(30.67 deg) all around
    assert rng.min() == pytest.approx(config.mount_height_m / np.tan(np.radians(30.67)), rel=1e-2)


def test_lidar_points_lie_on_the_terrain(flat_terrain):
    add_crater(flat_terrain, 15.0, 0.0, 10.0, 0.0)       # 15 m east of the rover
    pose = Pose(0.0, 0.0, np.pi / 2)                     # facing north: the crater is on the right (-y)
    pts = lidar_scan(flat_terrain, pose, LidarConfig(range_noise_m=0.0), seed=1)
    xy_map = rover_to_map(pose, pts[:, :2])
    ground = flat_terrain.height_at(0.0, 0.0)
    surface = flat_terrain.height_at(xy_map[:, 0], xy_map[:, 1]) - ground
    np.testing.assert_allclose(pts[:, 2], surface, atol=0.02)
    in_crater = pts[np.hypot(xy_map[:, 0] - 15.0, xy_map[:, 1]) < 5.0]
    assert len(in_crater) > 20
    assert np.all((in_crater[:, 1] < -9.9) & (in_crater[:, 1] > -20.1))    # to the right, 10-20 m away
    assert np.all(np.abs(in_crater[:, 0]) < 5.1)
    np.testing.assert_array_equal(lidar_scan(flat_terrain, pose, LidarConfig(), seed=1),
                                  lidar_scan(flat_terrain, pose, LidarConfig(), seed=1))


def test_stereo_disparity_matches_flat_ground(flat_config):
    # roughness flattened above 1 m: the ground stays a plane to ~3 cm but the detail gives the matcher texture
    terrain = make_terrain(flat_config(roughness_m=0.03, roughness_corner_m=1.0), seed=0)
    left, right, calib = stereo_pair(terrain, Pose(0.0, 0.0, 0.0), StereoConfig(), 90.0, 50.0, seed=0)
    assert left.shape == (864, 1176) and left.dtype == np.uint8
    K = np.array(calib["K"])
    assert calib["left"]["R_rover_cam"] == calib["right"]["R_rover_cam"]
    t_left, t_right = np.array(calib["left"]["t_rover_cam"]), np.array(calib["right"]["t_rover_cam"])
    assert np.linalg.norm(t_left - t_right) == pytest.approx(calib["baseline_m"])
    r = np.array(calib["left"]["R_rover_cam"])
    for v in (120, 300):
        ray = r @ np.linalg.inv(K) @ np.array([588.0, v, 1.0])
        depth = -t_left[2] / ray[2]                      # camera z of the ground point (ray has z_cam = 1)
        expected = K[0, 0] * calib["baseline_m"] / depth
        strip_l = left[v - 16:v + 16, 300:900].astype(np.float32)
        strip_r = right[v - 16:v + 16, 300:900].astype(np.float32)
        (shift, _), _ = cv2.phaseCorrelate(strip_r, strip_l, cv2.createHanningWindow(strip_l.shape[::-1], cv2.CV_32F))
        assert shift == pytest.approx(expected, abs=1.5)


def test_stereo_sky_above_horizon_and_beyond_range(flat_config):
    terrain = make_terrain(flat_config(size_m=100.0, res_m=0.2), seed=0)
    left, _, _ = stereo_pair(terrain, Pose(0.0, 0.0, 0.0), StereoConfig(tilt_deg=0.0, max_range_m=40.0),
                             90.0, 50.0, seed=0)
    assert left[:100].mean() < 3.0 and left[-100:].mean() > 20.0


def test_panned_stereo_sees_what_the_turned_rover_sees(flat_config):
    """Panning the mast by 30 deg renders the images of the rover turned by 30 deg (the pair turns about the
    mast); the calibration then carries the pan in R_rover_cam and t_rover_cam."""
    terrain = make_terrain(flat_config(size_m=100.0, res_m=0.2), seed=0)
    add_crater(terrain, 8.0, 5.0, 6.0, 0.0)
    small = dict(width_px=240, height_px=180)
    panned = stereo_pair(terrain, Pose(0.0, 0.0, 0.2), StereoConfig(pan_deg=30.0, **small), 90.0, 50.0, seed=3)
    turned = stereo_pair(terrain, Pose(0.0, 0.0, 0.2 + np.radians(30.0)), StereoConfig(**small), 90.0, 50.0, seed=3)
    np.testing.assert_array_equal(panned[0], turned[0])
    np.testing.assert_array_equal(panned[1], turned[1])
    c, s = np.cos(np.radians(30.0)), np.sin(np.radians(30.0))
    turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    for name in ("left", "right"):
        np.testing.assert_allclose(panned[2][name]["R_rover_cam"], turn @ np.array(turned[2][name]["R_rover_cam"]))
        np.testing.assert_allclose(panned[2][name]["t_rover_cam"], turn @ np.array(turned[2][name]["t_rover_cam"]))
    with pytest.raises(ValueError, match="pan_deg"):
        StereoConfig(pan_deg=200.0)


@pytest.mark.parametrize("kwargs", [{"n_beams": 0}, {"elevation_min_deg": 20.0, "elevation_max_deg": 10.0},
                                    {"max_range_m": 0.5}])
def test_bad_lidar_config(kwargs):
    with pytest.raises(ValueError, match="LidarConfig"):
        LidarConfig(**kwargs)


def test_lidar_models_set_the_beam_pattern_and_keep_overrides(flat_terrain):
    assert LidarConfig.model("hdl32") == LidarConfig()                    # the default is the HDL-32E
    dense = LidarConfig.model("hdl64", mount_height_m=1.8, range_noise_m=0.0)
    assert dense.n_beams == 64 and dense.mount_height_m == 1.8
    sparse = LidarConfig(mount_height_m=1.8, range_noise_m=0.0)
    # rings on flat ground 12-18 m out, where the KPP's 5-10 m craters lie: ~3x as many with the denser pattern
    rings = {}
    for name, config in (("hdl32", sparse), ("hdl64", dense)):
        pts = lidar_scan(flat_terrain, Pose(0.0, 0.0, 0.0), config, seed=0)
        rng = np.hypot(pts[:, 0], pts[:, 1])
        rings[name] = np.unique(np.round(rng[(rng > 12.0) & (rng < 18.0)], 1)).size   # one range per ring
    assert rings["hdl64"] >= 2.5 * rings["hdl32"] >= 2.5
    with pytest.raises(ValueError, match="hdl64"):
        LidarConfig.model("vlp16")
    assert set(LIDAR_MODELS) == {"hdl32", "hdl64"}


def test_pose_outside_terrain_rejected(flat_terrain):
    with pytest.raises(ValueError, match="outside"):
        stereo_pair(flat_terrain, Pose(500.0, 0.0, 0.0), StereoConfig(), 90.0, 50.0)
