"""Prior-guided detection: catalog craters predicted in view are fitted first and reported with their ids."""
from __future__ import annotations

import numpy as np
from test_detect_synthetic import lidar_scan

from onboard import CraterMap, Pose
from onboard.detect import CatalogPrior, FieldOfView, detect_lidar
from onboard.detect.prior_guided import predict_visible
from onboard.geometry import rover_to_map

POSE = Pose(100.0, 50.0, np.deg2rad(30.0))
CRATERS_ROVER = [(9.0, 2.0, 8.0, 1.6), (5.0, -7.0, 5.0, 1.0)]


def _catalog(extra: list[tuple[float, float, float]] = ()) -> CraterMap:
    xy = rover_to_map(POSE, np.array([c[:2] for c in CRATERS_ROVER] + [e[:2] for e in extra]))
    diam = [c[2] for c in CRATERS_ROVER] + [e[2] for e in extra]
    return CraterMap(xy[:, 0], xy[:, 1], diam, ids=np.arange(len(diam)) + 500)


def test_predicted_craters_are_fitted_and_labelled():
    scan = lidar_scan(CRATERS_ROVER, seed=4)
    # the belief is 0.8 m and 1 deg off; a catalog crater that is not on the ground is predicted too
    belief = Pose(POSE.x + 0.6, POSE.y - 0.5, POSE.heading + np.deg2rad(1.0))
    cmap = _catalog(extra=[(-10.0, 10.0, 8.0)])
    dets = detect_lidar(scan, prior=CatalogPrior(cmap, belief, position_sigma_m=1.0))
    assert sorted(dets.catalog_id.tolist()) == [500, 501]
    for cid, (cx, cy, diameter, _) in zip((500, 501), CRATERS_ROVER):
        i = int(np.flatnonzero(dets.catalog_id == cid)[0])
        # the fit finds the crater where it is, not where the wrong belief predicted it
        assert np.hypot(dets.x_forward_m[i] - cx, dets.y_left_m[i] - cy) < 0.1 * diameter


def test_blind_search_still_adds_uncatalogued_craters():
    scan = lidar_scan(CRATERS_ROVER, seed=5)
    cmap = _catalog()
    only_first = cmap.subset(np.array([0]))
    dets = detect_lidar(scan, prior=CatalogPrior(only_first, POSE, position_sigma_m=0.5))
    assert sorted(dets.catalog_id.tolist()) == [-1, 500]


def test_visibility_prediction_respects_field_of_view():
    cmap = _catalog(extra=[(-10.0, 10.0, 8.0), (80.0, 0.0, 8.0)])
    prior = CatalogPrior(cmap, POSE, 0.5)
    idx_all, _ = predict_visible(prior, FieldOfView(max_range_m=30.0), min_diameter_m=3.0)
    idx_front, xy = predict_visible(prior, FieldOfView(max_range_m=30.0, half_angle_rad=np.deg2rad(10.0)), 3.0)
    assert sorted(cmap.ids[idx_all].tolist()) == [500, 501, 502]
    assert cmap.ids[idx_front].tolist() == [500]
    assert np.allclose(xy[0], CRATERS_ROVER[0][:2])


def test_catalog_crater_on_a_larger_craters_wall_is_fitted_too():
    """A 5 m catalog crater inside a 14 m one's rim is reported beside it (nested suppression for guided fits);
    the plain rule, no centre inside a stronger find's rim, dropped it."""
    craters = [(12.0, 0.0, 14.0, 2.6), (6.0, 3.0, 5.0, 1.0)]
    scan = lidar_scan(craters, seed=7)
    pose = Pose(0.0, 0.0, 0.0)
    cmap = CraterMap(np.array([c[0] for c in craters]), np.array([c[1] for c in craters]),
                     np.array([c[2] for c in craters]), ids=np.array([1, 2]))
    dets = detect_lidar(scan, prior=CatalogPrior(cmap, pose, position_sigma_m=0.5))
    assert sorted(dets.catalog_id.tolist()) == [1, 2]
    i = int(np.flatnonzero(dets.catalog_id == 2)[0])
    assert np.hypot(dets.x_forward_m[i] - 6.0, dets.y_left_m[i] - 3.0) < 1.0
    assert abs(dets.diameter_m[i] - 5.0) < 1.5


def test_nested_suppression_keeps_inner_craters_and_drops_duplicates():
    from onboard.detect.cloud import suppress_overlaps
    from onboard.detect.rim_fit import RimFit

    def fit(cx: float, radius: float, score: float) -> RimFit:
        return RimFit(cx=cx, cy=0.0, radius=radius, depth=0.3 * radius, z0=0.0, score=score, sigma_xy=0.3,
                      sigma_radius=0.3, n_inside=20, n_core=10, n_points=200, at_bound=False)
    big, inner, duplicate = fit(0.0, 7.0, 900.0), fit(5.0, 2.5, 300.0), fit(0.5, 6.5, 500.0)
    assert suppress_overlaps([big, inner, duplicate], 1.0) == [big]
    assert suppress_overlaps([big, inner, duplicate], 1.0, nested=True) == [big, inner]


def test_one_joint_solve_equals_guided_fits_then_blind_search():
    """``detect_in_cloud`` fits the guided starts and every blind candidate in one solve and drops the explained
    candidates afterwards; that must give what fitting the guided craters first and then searching the rest gives."""
    from onboard.detect.cloud import prepare_cloud, search_craters
    from onboard.detect.lidar import LidarDetectorConfig
    from onboard.detect.prior_guided import detect_in_cloud, guided_fits

    scan = lidar_scan(CRATERS_ROVER + [(-9.0, 6.0, 6.0, 1.2)], seed=6)
    config = LidarDetectorConfig()
    cloud = prepare_cloud(scan, np.full(len(scan), config.noise_m), config.cloud, (0.0, 0.0, config.sensor_height_m))
    fov = FieldOfView(max_range_m=config.cloud.max_range_m)
    prior = CatalogPrior(_catalog(), POSE, position_sigma_m=0.5)
    joint = detect_in_cloud(cloud, config.cloud, fov, prior)
    guided, ids = guided_fits(cloud, prior, fov, config.cloud)
    blind = search_craters(cloud, config.cloud, fov.sensor_xy, exclude=guided)
    assert sorted(ids) == [500, 501] and len(blind) >= 1
    expected = sorted((round(f.cx, 6), round(f.cy, 6), round(2 * f.radius, 6)) for f in guided + blind)
    got = sorted(zip(joint.x_forward_m.round(6), joint.y_left_m.round(6), joint.diameter_m.round(6)))
    assert got == expected
