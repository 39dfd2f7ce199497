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
