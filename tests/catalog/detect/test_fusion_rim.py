"""Fused-circle refinement by the image rim fit, and the geometry provenance it leaves."""
from __future__ import annotations

import warnings

import numpy as np
import pandas as pd
import pytest

from catalog.detect.fusion import fuse
from catalog.detect.pipeline import IMAGE_RIM_SUFFIX, DetectConfig, detect_craters
from catalog.detect.rim import fit_image_rims
from sim.orbital import orbital_image
from sim.sfd import SizeFrequency
from sim.terrain import TerrainConfig, add_crater, make_terrain

RES = 0.5


def _one_crater_image(diameter_m: float, degradation: float, azimuth: float, incidence: float):
    config = TerrainConfig(size_m=100.0, res_m=RES, sfd=SizeFrequency(n_ref_per_km2=1e-9), roughness_m=0.0,
                           albedo_variation=0.0, boulder_density_per_km2=0.0)
    terrain = make_terrain(config, seed=0)
    add_crater(terrain, 3.0, -2.0, diameter_m, degradation)
    image, _ = orbital_image(terrain, RES, azimuth, incidence, seed=1)
    col, row = terrain.map_to_pixel(3.0, -2.0)
    return image, float(col), float(row), diameter_m / RES


@pytest.mark.parametrize("degradation, azimuth, incidence", [(0.1, 135.0, 60.0), (0.7, 250.0, 75.0)])
def test_image_rim_fit_recovers_a_crater_from_a_poor_guess(degradation, azimuth, incidence):
    image, col, row, d_px = _one_crater_image(16.0, degradation, azimuth, incidence)
    guess = np.array([[col + 1.5, row - 1.0, 0.88 * d_px]])
    fit = fit_image_rims(image, guess, azimuth)
    assert fit.ok[0]
    assert fit.diameter_px[0] == pytest.approx(d_px, rel=0.06)     # the guess is 12 % small
    assert np.hypot(fit.col[0] - col, fit.row[0] - row) < 0.05 * d_px
    assert 0 < fit.sigma_diameter_px[0] < 0.1 * d_px


def test_image_rim_fit_rejects_a_featureless_image():
    rng = np.random.default_rng(0)
    image = (120 + rng.normal(0, 1, (120, 120))).astype(np.float32)
    fit = fit_image_rims(image, np.array([[60.0, 60.0, 30.0]]), 45.0)
    assert not fit.ok[0]
    assert len(fit_image_rims(image, np.zeros((0, 3)), 45.0).ok) == 0


def test_fusion_records_which_detector_gave_the_circle():
    cnn = pd.DataFrame({"image_col_px": [10.0], "image_row_px": [10.0], "image_diameter_px": [20.0],
                        "confidence": [0.9]})
    dem = pd.DataFrame({"image_col_px": [11.0, 300.0], "image_row_px": [10.0, 300.0],
                        "image_diameter_px": [21.0, 30.0], "confidence": [0.6, 0.9]})
    out = fuse({"cnn": cnn, "dem": dem}).set_index("detector")
    assert out.loc["cnn+dem", "geometry_source"] == "cnn" and out.loc["dem", "geometry_source"] == "dem"


def test_detect_refines_fused_circles_only_with_the_sun_given():
    # a 16 m bowl on smooth ground: the CNN circle is 24-43 % too large there (both the round-2 and the round-9
    # weights); on a fresher 20 m bowl the round-9 circle (+41 %) lies outside the rim fit's reach
    image, col, row, d_px = _one_crater_image(16.0, 0.3, 135.0, 65.0)
    sun = {"sun_azimuth_deg": 135.0, "sun_incidence_deg": 65.0}
    given = detect_craters(image=image, resolution_m=RES, **sun)
    unrefined = detect_craters(image=image, resolution_m=RES, config=DetectConfig(image_rim=None), **sun)
    estimated = detect_craters(image=image, resolution_m=RES)
    assert given["geometry_source"].str.endswith(IMAGE_RIM_SUFFIX).any()
    assert not estimated["geometry_source"].str.endswith(IMAGE_RIM_SUFFIX).any()
    assert not unrefined["geometry_source"].str.endswith(IMAGE_RIM_SUFFIX).any()

    def error(found: pd.DataFrame) -> float:
        best = found.iloc[np.argmin(np.hypot(found.image_col_px - col, found.image_row_px - row))]
        return abs(best.image_diameter_px / d_px - 1.0)
    assert error(given) < 0.5 * error(unrefined)


@pytest.mark.parametrize("beside", [True, False])
def test_detect_gives_the_same_craters_on_one_worker_or_two(beside: bool):
    image, *_ = _one_crater_image(20.0, 0.2, 135.0, 65.0)
    sun = {"sun_azimuth_deg": 135.0, "sun_incidence_deg": 65.0}
    two = detect_craters(image=image, resolution_m=RES, config=DetectConfig(cnn_beside_classical=beside), **sun)
    one = detect_craters(image=image, resolution_m=RES, config=DetectConfig(workers=1), **sun)
    assert len(two) >= 1
    pd.testing.assert_frame_equal(one, two)


def test_image_rim_fit_on_threads_equals_the_serial_fit():
    image, col, row, d_px = _one_crater_image(16.0, 0.3, 135.0, 70.0)
    rng = np.random.default_rng(3)
    n = 700                                                   # several worker shares, some rays off the raster
    guesses = np.column_stack([rng.uniform(-5, image.shape[1] + 5, n), rng.uniform(-5, image.shape[0] + 5, n),
                               rng.uniform(6, 40, n)])
    guesses[0] = (col + 1.0, row, 0.9 * d_px)
    filters_before = list(warnings.filters)
    serial = fit_image_rims(image, guesses, 135.0, workers=1)
    threaded = fit_image_rims(image, guesses, 135.0, workers=3)
    assert warnings.filters == filters_before
    assert serial.ok[0] and 0 < serial.ok.sum() < n
    for name in serial.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(threaded, name), getattr(serial, name), err_msg=name)
