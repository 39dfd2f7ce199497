"""Image detectors: sun estimation, shape-from-shading, shadow arcs, shadow depths."""
from __future__ import annotations

import numpy as np
import pytest

from catalog.detect.classical_image import detect_image_craters
from catalog.detect.eval_terrain import render_shaded, sensor_image
from catalog.detect.matching import match_detections
from catalog.detect.measure import shadow_depths
from catalog.detect.shading import estimate_sun_azimuth, estimate_sun_incidence, relative_radiance


def _recall(found, tile) -> float:
    truth = tile.craters
    keep = ((truth["diameter_px"] >= 10) & (truth["depth_ratio"] >= 0.05)).to_numpy()
    res = match_detections(found[["image_col_px", "image_row_px", "image_diameter_px"]].to_numpy(),
                           found["confidence"].to_numpy(), truth[["col_px", "row_px", "diameter_px"]].to_numpy())
    return float(res.truth_matched[keep].mean())


@pytest.mark.parametrize("azimuth, incidence", [(135.0, 65.0), (300.0, 82.0)])
def test_image_detector_recall_and_sun_estimates(small_tile, azimuth, incidence):
    image = sensor_image(render_shaded(small_tile.height, small_tile.res_m, azimuth, incidence), seed=1)
    est = estimate_sun_azimuth(image)
    assert abs((est - azimuth + 180) % 360 - 180) < 25
    assert abs(estimate_sun_incidence(relative_radiance(image)) - incidence) < 12
    known = detect_image_craters(image, azimuth, incidence)
    assert _recall(known.craters, small_tile) >= 0.55
    blind = detect_image_craters(image)
    assert _recall(blind.craters, small_tile) >= 0.5


def test_shadow_depth_paraboloid():
    # a paraboloid of D = 40 px, d = 8 px at incidence 80: L = D - tan(10) D^2 / (4 d)
    tan_e = np.tan(np.radians(10.0))
    length = 40.0 - tan_e * 40.0 ** 2 / (4 * 8.0)
    depth = shadow_depths(np.array([40.0]), np.array([length]), 80.0)
    assert depth.depth_px[0] == pytest.approx(8.0, rel=1e-6)
    assert 0 < depth.sigma_px[0] < 2.5  # the 25 % paraboloid model error dominates
    assert np.isnan(shadow_depths(np.array([40.0]), np.array([0.0]), 80.0).depth_px[0])


def test_blank_image_is_an_error():
    with pytest.raises(ValueError, match="^img.png: image is blank"):
        relative_radiance(np.full((64, 64), 7, np.uint8), "img.png")
