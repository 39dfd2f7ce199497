"""Stereo front end: geometry of the disparity-to-cloud step, input checks, and rendered crater views
(the seed paper's failure cases: crater partly outside the field of view, near rim not visible, crater filling
the image)."""
from __future__ import annotations

import numpy as np
import pytest

from onboard.detect import StereoCalibration, detect_stereo
from onboard.detect.stereo import StereoDetectorConfig, disparity_to_points

F_PX, W, H, BASELINE, MAST, TILT = 3400.0, 1176, 864, 0.27, 1.5, np.radians(10.0)


def _calib_dict() -> dict:
    level = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])     # columns: cam axes in rover frame
    c, s = np.cos(TILT), np.sin(TILT)
    r = level @ np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])
    k = [[F_PX, 0.0, (W - 1) / 2], [0.0, F_PX, (H - 1) / 2], [0.0, 0.0, 1.0]]
    return {"K": k, "baseline_m": BASELINE, "left": {"R_rover_cam": r.tolist(), "t_rover_cam": [0.0, 0.135, MAST]}}


def test_flat_ground_disparity_gives_points_on_the_ground():
    cal = StereoCalibration.from_dict(_calib_dict())
    cfg = StereoDetectorConfig(downsample=1, point_stride=8)
    v, u = np.mgrid[0:H, 0:W].astype(float)
    rays = np.stack([(u - cal.K[0, 2]) / F_PX, (v - cal.K[1, 2]) / F_PX, np.ones_like(u)], -1)
    rover = rays @ cal.R_rover_from_cam.T
    depth = np.where(rover[..., 2] < -1e-3, -MAST / np.minimum(rover[..., 2], -1e-3), np.nan)   # camera z to z=0
    disp = F_PX * BASELINE / depth
    pts, sigma = disparity_to_points(disp, cal.K, cal, cfg)
    assert len(pts) > 1000
    assert np.abs(pts[:, 2]).max() < 1e-6
    assert pts[:, 0].min() > 3.0 and np.all(sigma > 0)
    far = pts[:, 0] > 20.0
    assert sigma[far].mean() > sigma[~far].mean()          # triangulation error grows with range


def test_calibration_and_image_errors_are_clear():
    cal = _calib_dict()
    with pytest.raises(ValueError, match="calib: missing key 'left'"):
        StereoCalibration.from_dict({k: v for k, v in cal.items() if k != "left"})
    with pytest.raises(ValueError, match="calib"):
        StereoCalibration.from_dict({**cal, "baseline_m": -1.0})
    img = np.zeros((H, W), np.uint8)
    with pytest.raises(ValueError, match="right"):
        detect_stereo(img, img[:100], cal)
    with pytest.raises(ValueError, match="left"):
        detect_stereo(np.zeros((8, 8)), np.zeros((8, 8)), cal)
    with pytest.raises(ValueError, match="left"):
        detect_stereo(np.full((H, W), np.nan), img, cal)


def test_textureless_pair_gives_no_detections():
    img = np.full((H, W), 90, np.uint8)
    assert len(detect_stereo(img, img, _calib_dict())) == 0


# -- rendered views (simulator terrain + Hapke-shaded stereo pair) ---------------------------------------------
def _patch(diameter_m: float):
    from pipelines.bench.onboard import KppConfig, patch_with_crater

    return patch_with_crater(seed=31, diameter_m=diameter_m, config=KppConfig(patch_m=120.0))


def _render(terrain, diameter_m: float, near_rim_m: float, yaw_deg: float = 0.0):
    from onboard.geometry import map_to_rover
    from pipelines.bench.onboard import view_pose
    from sim.rover import StereoConfig, stereo_pair

    pose = view_pose(diameter_m, near_rim_m, approach_deg=30.0, yaw_offset_deg=yaw_deg)
    left, right, calib = stereo_pair(terrain, pose, StereoConfig(), 135.0, 60.0, seed=5)
    return left, right, calib, map_to_rover(pose, np.array([[0.0, 0.0]]))[0], pose


def _nearest(dets, xy) -> tuple[float, int]:
    if not len(dets):
        return np.inf, -1
    d = np.hypot(dets.x_forward_m - xy[0], dets.y_left_m - xy[1])
    return float(d.min()), int(np.argmin(d))


def test_rendered_crater_straight_ahead_is_found():
    left, right, calib, xy, _ = _render(_patch(10.0), 10.0, near_rim_m=8.0)
    dets = detect_stereo(left, right, calib)
    err, i = _nearest(dets, xy)
    assert err < 1.5
    assert abs(dets.diameter_m[i] - 10.0) < 3.0


@pytest.mark.slow
@pytest.mark.parametrize(("diameter_m", "near_rim_m"), [(10.0, 2.0), (20.0, 3.0)],
                         ids=["near_rim_not_visible", "fills_image"])
def test_rendered_failure_cases_of_the_paper(diameter_m, near_rim_m):
    """Near rim closer than the bottom of the image, and a large crater filling the view: the levelled,
    rover-anchored ground model keeps the back wall from being taken for ground."""
    left, right, calib, xy, _ = _render(_patch(diameter_m), diameter_m, near_rim_m)
    err, _ = _nearest(detect_stereo(left, right, calib), xy)
    assert err < 0.25 * diameter_m


@pytest.mark.slow
def test_rendered_crater_partly_outside_fov_found_with_prior():
    """Half of the crater outside the image: the prior-guided fit (catalog diameter and predicted position,
    belief 0.7 m off) recovers it and names its catalog id."""
    from onboard import CraterMap, Pose
    from onboard.detect import CatalogPrior
    from pipelines.bench.onboard import TARGET_ID

    terrain = _patch(10.0)
    left, right, calib, xy, pose = _render(terrain, 10.0, near_rim_m=8.0, yaw_deg=9.85)
    cr = terrain.craters[terrain.craters.diameter_m >= 3.0]
    belief = Pose(pose.x + 0.5, pose.y - 0.5, pose.heading)
    prior = CatalogPrior(CraterMap(cr.x_m, cr.y_m, cr.diameter_m, ids=cr.crater_id), belief, 1.0)
    dets = detect_stereo(left, right, calib, prior=prior)
    err, i = _nearest(dets, xy)
    assert err < 2.0 and dets.catalog_id[i] == TARGET_ID
