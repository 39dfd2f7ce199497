"""Lidar crater detector on analytic scans: accuracy, partial views, clutter rejection, bad input."""
from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest
from test_detect_synthetic import SENSOR_HEIGHT_M, lidar_scan

from onboard.detect import CloudDetectorConfig, CraterDetections, LidarDetectorConfig, detect_lidar
from onboard.detect.cloud import blind_accept, fit_starts, prepare_cloud
from onboard.detect.cloud import plausible as plausible_fit
from onboard.detect.rim_fit import RimFit
from onboard.detect.stereo import StereoDetectorConfig

# within ~10 m of the lidar: farther, its sparse rings see little of a crater's interior
CRATERS = [(9.0, 2.0, 6.0, 1.2), (5.0, -7.0, 5.0, 1.0), (-10.0, 8.0, 14.0, 2.8)]


@pytest.fixture(scope="module")
def scan() -> np.ndarray:
    return lidar_scan(CRATERS, seed=1)


def _match(dets: CraterDetections, cx: float, cy: float, diameter: float) -> int | None:
    d = np.hypot(dets.x_forward_m - cx, dets.y_left_m - cy)
    i = int(np.argmin(d)) if len(dets) else -1
    return i if i >= 0 and d[i] < 0.5 * diameter else None


def test_synthetic_scans_use_the_detector_mount_height():
    assert LidarDetectorConfig().sensor_height_m == SENSOR_HEIGHT_M


def test_finds_every_crater_with_accurate_centre_and_diameter(scan):
    dets = detect_lidar(scan)
    assert len(dets) == len(CRATERS)
    for cx, cy, diameter, _ in CRATERS:
        i = _match(dets, cx, cy, diameter)
        assert i is not None, (cx, cy)
        assert np.hypot(dets.x_forward_m[i] - cx, dets.y_left_m[i] - cy) < 0.1 * diameter
        assert abs(dets.diameter_m[i] - diameter) < 0.1 * diameter
        assert 0 < dets.sigma_m[i] < 1.0 and 0 < dets.confidence[i] <= 1.0
    assert dets.as_array().shape == (3, 4)
    assert np.all(dets.catalog_id == -1)


def test_flat_ground_with_boulders_and_holes_gives_no_craters():
    boulders = [(6.0, 3.0, 0.8), (-9.0, -4.0, 1.2), (12.0, -6.0, 1.0)]
    pts = lidar_scan(boulders=boulders, seed=2)
    # a hole in the cloud that is not a crater (dropouts, e.g. a dark patch): no returns in a 4 m disc
    hole = np.hypot(pts[:, 0] - 10.0, pts[:, 1] - 10.0) < 4.0
    assert len(detect_lidar(pts[~hole])) == 0


def test_partial_arc_only_far_half_visible():
    """A crater seen only through a 90 deg sector of the scan (the rest cut away) is still found."""
    pts = lidar_scan([(8.0, 0.0, 8.0, 1.6)], seed=3)
    bearing = np.degrees(np.arctan2(pts[:, 1] - 0.0, pts[:, 0] - 8.0))
    keep = np.abs(bearing) < 80.0       # only the half of the crater beyond its centre
    dets = detect_lidar(pts[keep | (np.hypot(pts[:, 0] - 8.0, pts[:, 1]) > 8.0)])
    i = _match(dets, 8.0, 0.0, 8.0)
    assert i is not None
    assert abs(dets.diameter_m[i] - 8.0) < 1.2


def test_bad_input_is_empty_or_clear_error():
    assert len(detect_lidar(np.zeros((0, 3)))) == 0
    assert len(detect_lidar(np.full((100, 3), np.nan))) == 0
    assert len(detect_lidar(np.array([[1.0, 2.0, 0.0]] * 5))) == 0
    sky_only = np.column_stack([np.zeros(50), np.zeros(50), np.linspace(5, 10, 50)])  # no ground at all
    assert len(detect_lidar(sky_only)) == 0
    with pytest.raises(ValueError, match="points"):
        detect_lidar(np.zeros((10, 2)))


def test_nan_returns_are_ignored(scan):
    noisy = scan.copy()
    noisy[::25] = np.nan
    clean, dets = detect_lidar(scan), detect_lidar(noisy)
    assert len(dets) == len(clean)
    assert np.allclose(np.sort(dets.diameter_m), np.sort(clean.diameter_m), atol=0.5)


def test_cycle_time_within_budget(scan):
    detect_lidar(scan)
    t0 = time.process_time()                      # CPU time: the cost on one core, whatever else the machine runs
    for _ in range(3):
        detect_lidar(scan)
    assert (time.process_time() - t0) / 3 < 0.4   # budget 0.2 s per cycle; margin for slower CI cores


def test_config_is_honoured(scan):
    dets = detect_lidar(scan, LidarDetectorConfig(cloud=CloudDetectorConfig(min_diameter_m=7.0)))
    assert np.all(dets.diameter_m >= 7.0)
    assert len(dets) == 1


def test_far_shallow_blind_finds_are_rejected():
    config = CloudDetectorConfig()

    def fit_at(x: float, depth: float) -> RimFit:
        return RimFit(cx=x, cy=0.0, radius=2.5, depth=depth, z0=0.0, score=1.5 * config.min_score, sigma_xy=0.3,
                      sigma_radius=0.3, n_inside=20, n_core=10, n_points=200, at_bound=False)
    shallow, fair, bowl = 0.07 * 5.0, 0.09 * 5.0, 0.15 * 5.0    # depth / D 0.07 (an undulation), 0.09, 0.15
    assert not blind_accept(fit_at(8.0, shallow), config, (0.0, 0.0))
    assert blind_accept(fit_at(8.0, fair), config, (0.0, 0.0))         # near: only the blind floor applies
    assert not blind_accept(fit_at(18.0, fair), config, (0.0, 0.0))    # far: the stricter floor
    assert blind_accept(fit_at(18.0, bowl), config, (0.0, 0.0))
    assert blind_accept(fit_at(18.0, shallow), StereoDetectorConfig().cloud, (0.0, 0.0))   # off for stereo


def test_kpp_visibility_rule_counts_returns_inside_the_bowl():
    """The KPP's 'bowl visible' rule: a near view sees the bowl; the same scan with the bowl's returns removed
    does not."""
    from onboard.geometry import map_to_rover
    from pipelines.bench.onboard import KppConfig, bowl_returns, patch_with_crater, view_pose
    from sim.rover import lidar_scan as sim_scan

    config = KppConfig(patch_m=80.0)
    terrain = patch_with_crater(seed=31, diameter_m=10.0, config=config)
    pose = view_pose(10.0, near_rim_m=5.0, approach_deg=30.0)
    pts = sim_scan(terrain, pose, config.lidar(), seed=1)
    assert bowl_returns(pts, terrain, pose, config) >= 50
    centre = map_to_rover(pose, np.array([[0.0, 0.0]]))[0]
    outside = np.hypot(pts[:, 0] - centre[0], pts[:, 1] - centre[1]) > 5.0
    assert bowl_returns(pts[outside], terrain, pose, config) == 0


def test_scale_normalised_ranking_keeps_a_wide_bowl_among_many_small_pits():
    """Ten sharp 1 m pits outrank a wide, shallower 8 m bowl by contrast alone; ranked by contrast x sqrt(radius)
    (the lidar setting) the bowl is kept within the candidate cap."""
    from onboard.detect.depression import DepressionConfig, find_depressions

    g = np.arange(-20.0, 20.0, 0.25)
    x, y = (a.ravel() for a in np.meshgrid(g, g))
    dz = -0.3 * np.clip(1.0 - ((x - 5.0) ** 2 + (y - 8.0) ** 2) / 4.0 ** 2, 0.0, None)
    for px in range(-15, 15, 6):
        for py in (-15.0, -8.0):
            dz -= 1.2 * np.exp(-((x - px) ** 2 + (y - py) ** 2) / (2 * 0.4 ** 2))

    def finds_bowl(power: float) -> bool:
        cands = find_depressions(x, y, dz, DepressionConfig(max_candidates=6, rank_radius_power=power))
        return any(np.hypot(c.cx - 5.0, c.cy - 8.0) < 1.0 for c in cands)

    assert not finds_bowl(0.0)
    assert finds_bowl(LidarDetectorConfig().cloud.depression.rank_radius_power)


def test_the_blind_disc_under_the_lidar_is_not_a_crater():
    """The lowest beam meets flat ground ~3 m out, so a fit started at the rover beside a real crater sees a
    'bowl' edged by the first ring with the wall dropping on one side: it scores like a crater, but nothing was
    observed in its middle although the sensor stands inside its rim. The real crater's own fit is kept."""
    config = LidarDetectorConfig()
    pts = lidar_scan([(5.5, 0.0, 7.7, 1.2)], seed=0)
    cloud = prepare_cloud(pts, np.full(len(pts), config.noise_m), config.cloud, (0.0, 0.0, config.sensor_height_m))
    disc, real = fit_starts(cloud, np.array([[0.0, 0.0, 3.0], [1.0, 0.5, 3.5]]), np.array([1.5, 5.0]), config.cloud)
    assert np.hypot(disc.cx, disc.cy) < disc.radius and disc.n_core == 0
    guided = 0.7      # PriorGuidedConfig.score_factor: a guided start beside a catalog crater
    assert plausible_fit(replace(disc, n_core=1), config.cloud, (0.0, 0.0), guided)   # only the core test rejects it
    assert not plausible_fit(disc, config.cloud, (0.0, 0.0), guided)
    assert plausible_fit(real, config.cloud, (0.0, 0.0)) and real.n_core > 10
    assert abs(real.cx - 5.5) < 0.3


def test_far_bowls_between_rings_are_exempt_from_the_core_test():
    config = CloudDetectorConfig()
    far = RimFit(cx=15.0, cy=0.0, radius=2.5, depth=0.6, z0=0.0, score=2 * config.min_score, sigma_xy=0.3,
                 sigma_radius=0.3, n_inside=20, n_core=0, n_points=200, at_bound=False)
    assert plausible_fit(far, config, (0.0, 0.0))
    assert not plausible_fit(replace(far, cx=1.0), config, (0.0, 0.0))       # the sensor inside its rim, middle unseen
    assert plausible_fit(replace(far, cx=1.0, n_core=3), config, (0.0, 0.0))
