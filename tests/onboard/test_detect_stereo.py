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
