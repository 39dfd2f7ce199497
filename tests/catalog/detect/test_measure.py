"""Depth measurements: DTM depth selection (rim-to-floor / model fit), the d/D prior, shadow sigmas and bounds, their
combination."""
from __future__ import annotations

import cv2
import numpy as np
import pandas as pd
import pytest

from catalog.detect.depth_fit import DepthFitConfig
from catalog.detect.measure import (DepthPriorConfig, Depths, MeasureConfig, ShadowBoundConfig, apply_upper_bound,
                                    combine_depths, dim_wall_tilt_deg, dtm_depths, prior_log_ratio, shadow_depths,
                                    shrink_to_prior)
from catalog.detect.pipeline import depth_prior_covariates


def _bowl(shape, col, row, diameter, depth):
    rows, cols = np.mgrid[0:shape[0], 0:shape[1]].astype(float)
    rho = np.hypot(cols - col, rows - row) / (diameter / 2.0)
    rim = 0.2 * depth
    return np.where(rho <= 1.0, rim - depth * (1.0 - rho ** 2), rim * np.clip(rho, 1.0, None) ** -3.0)


def test_dtm_depths_fit_unresolved_craters_and_read_resolved_ones():
    dtm = _bowl((300, 300), 70.0, 70.0, 14.0, 2.1) + _bowl((300, 300), 190.0, 190.0, 120.0, 18.0)
    dtm = cv2.GaussianBlur(dtm.astype(np.float32), (0, 0), 2.5)
    circles = np.array([[70.0, 70.0, 14.0], [190.0, 190.0, 120.0]])
    config = MeasureConfig(depth_fit=DepthFitConfig(psf_sigma_px=2.5))
    out = dtm_depths(dtm, circles, config)
    assert list(out.source) == ["model", "rim"]  # R = 7 px < 2.5 / 0.12; R = 60 px resolved
    np.testing.assert_allclose(out.depth_px, [2.1, 18.0], rtol=0.08)
    assert np.all(out.sigma_px > 0)
    empty = dtm_depths(dtm, np.zeros((0, 3)), config)
    assert empty.depth_px.shape == empty.source.shape == (0,)


def test_shadow_sigma_includes_the_model_error():
    diameter, incidence, depth = np.array([40.0]), 80.0, 8.0
    length = diameter - np.tan(np.radians(10.0)) * diameter ** 2 / (4.0 * depth)
    plain = shadow_depths(diameter, length, incidence, config=MeasureConfig(shadow_model_sigma_fraction=0.0))
    with_model = shadow_depths(diameter, length, incidence, config=MeasureConfig(shadow_model_sigma_fraction=0.2))
    assert with_model.depth_px[0] == pytest.approx(depth)
    assert with_model.sigma_px[0] == pytest.approx(np.hypot(plain.sigma_px[0], 0.2 * depth))
    assert list(with_model.source) == ["shadow"]


def test_dim_wall_tilt_is_where_lommel_seeliger_reaches_the_dark_fraction():
    tilts = [dim_wall_tilt_deg(incidence, 0.5) for incidence in (55.0, 70.0, 85.0)]
    assert tilts[0] > tilts[1] > tilts[2] > 0.0  # lower sun: a slighter tilt already reads dark
    for incidence, tilt in zip((55.0, 70.0, 85.0), tilts):
        i, t = np.radians(incidence), np.radians(tilt)
        ratio = (np.cos(i + t) / (np.cos(i + t) + np.cos(t))) / (np.cos(i) / (np.cos(i) + 1.0))
        assert ratio == pytest.approx(0.5, abs=2e-3)


def test_short_dark_runs_read_as_dim_walls():
    """A short run at moderate incidence is the dim upper wall of a shallow bowl: L = D/2 - tan(dim) D^2 / (8 d);
    runs past the centre are cast shadows, read as before."""
    diameter, incidence, depth = np.array([40.0]), 60.0, 4.0
    tan_dim = np.tan(np.radians(dim_wall_tilt_deg(incidence, MeasureConfig().shadow_length.dark_fraction)))
    short = diameter / 2.0 - tan_dim * diameter ** 2 / (8.0 * depth)
    assert shadow_depths(diameter, short, incidence).depth_px[0] == pytest.approx(depth, rel=1e-6)
    cast_only = shadow_depths(diameter, short, incidence, config=MeasureConfig(shadow_dimmed_walls=False))
    assert cast_only.depth_px[0] > 1.5 * depth
    long = np.array([30.0])
    cast = np.tan(np.radians(30.0)) * 40.0 ** 2 / (4.0 * 10.0)
    assert shadow_depths(diameter, long, incidence).depth_px[0] == pytest.approx(cast)


def test_combine_depths_inverse_variance():
    nan = np.nan
    dtm = Depths(np.array([10.0, 4.0, nan, nan]), np.array([1.0, 1.0, nan, nan]),
                 np.array(["model", "rim", "", ""], object))
    shadow = Depths(np.array([12.0, nan, 6.0, nan]), np.array([2.0, nan, 0.5, nan]),
                    np.array(["shadow", "", "shadow", ""], object))
    out = combine_depths(dtm, shadow)
    w_dtm, w_shadow = (10.0 / 1.0) ** 2, (12.0 / 2.0) ** 2  # inverse relative variances
    mean = np.exp((w_dtm * np.log(10.0) + w_shadow * np.log(12.0)) / (w_dtm + w_shadow))
    assert 10.0 < out.depth_px[0] < 11.0  # nearer the relatively more precise DTM reading
    assert out.depth_px[0] == pytest.approx(mean)
    assert out.sigma_px[0] == pytest.approx(mean / np.sqrt(w_dtm + w_shadow))
    np.testing.assert_array_equal(out.depth_px[1:3], [4.0, 6.0])
    assert np.isnan(out.depth_px[3]) and np.isnan(out.sigma_px[3])
    assert list(out.source) == ["combined", "rim", "shadow", ""]


def test_prior_shrinks_noisy_readings_most():
    """Readings of 40 craters at d/D 0.1 centre the prior; a noisy outlier moves most of the way to it, a precise
    one barely; too few readings leave the depths unchanged."""
    diameter = np.full(42, 20.0)
    depth = np.r_[np.full(40, 2.0), 4.0, 4.0]
    sigma = np.r_[np.full(40, 0.5), 4.0, 0.2]  # the noisy outlier (sigma 100 %), the precise one (5 %)
    readings = Depths(depth, sigma, np.full(42, "model", object))
    config = DepthPriorConfig(log_sigma=0.28)
    centre = prior_log_ratio(readings, diameter, config)
    assert centre.shape == (42,) and np.ptp(centre) == 0.0  # no covariates: one centre for the site
    assert centre[0] == pytest.approx(np.log(0.1), abs=0.02)  # the robust fit barely feels the precise outlier
    out = shrink_to_prior(readings, diameter, config)
    assert 2.0 < out.depth_px[40] < 2.3 and out.sigma_px[40] < 0.3 * out.depth_px[40]
    assert 3.9 < out.depth_px[41] < 4.0
    w_prior, w_reading = 0.28 ** -2, (2.0 / 0.5) ** 2  # readings at the prior's centre stay there, sharper
    np.testing.assert_allclose(out.depth_px[:40], 2.0, rtol=0.01)
    np.testing.assert_allclose(out.sigma_px[:40], 2.0 / np.sqrt(w_prior + w_reading), rtol=0.01)
    assert list(out.source) == list(readings.source)
    few = Depths(depth[:10], sigma[:10])
    assert prior_log_ratio(few, diameter[:10], config) is None
    assert shrink_to_prior(few, diameter[:10], config) is few


def test_shadowless_rim_gives_an_upper_bound():
    diameter, incidence = np.array([40.0, 40.0, 40.0]), 60.0
    out = shadow_depths(diameter, np.array([0.0, np.nan, 20.0]), incidence)
    tilt = min(30.0, dim_wall_tilt_deg(incidence, MeasureConfig().shadow_length.dark_fraction))
    assert np.isnan(out.depth_px[:2]).all() and np.isfinite(out.depth_px[2])
    assert out.upper_px[0] == pytest.approx(np.tan(np.radians(tilt)) * 40.0 / 4.0)
    assert np.isnan(out.upper_px[1:]).all()
    cast_only = shadow_depths(diameter[:1], np.array([0.0]), incidence, config=MeasureConfig(shadow_dimmed_walls=False))
    assert cast_only.upper_px[0] == pytest.approx(np.tan(np.radians(30.0)) * 40.0 / 4.0)
    assert shadow_depths(diameter, np.zeros(3), incidence, config=MeasureConfig(no_shadow_bound=None)).upper_px is None


def test_upper_bound_pulls_deep_readings_down_unless_contradicted():
    config = ShadowBoundConfig(log_offset=0.3, log_sigma=0.2, outlier_probability=0.05)
    upper = np.array([2.0, 2.0, 2.0, 0.2, np.nan])
    depth, sigma = np.array([1.0, 4.0, 4.0, 4.0, 4.0]), np.array([0.1, 1.2, 0.2, 1.2, 1.2])
    out, out_sigma = apply_upper_bound(depth, sigma, upper, config)
    assert out[0] == pytest.approx(1.0, rel=0.02)  # far below the bound: unchanged
    assert 2.0 < out[1] < 3.2 and out_sigma[1] < sigma[1]  # uncertain and above the bound: pulled towards it
    assert out[2] > 3.6  # precise reading far above the bound: the missing run is more likely an outlier
    assert out[3] == pytest.approx(4.0, rel=0.02)  # a bound far below any plausible depth is discounted
    assert out[4] == 4.0 and out_sigma[4] == 1.2
    none = apply_upper_bound(depth, sigma, upper, ShadowBoundConfig(outlier_probability=0.0))[0]
    assert none[3] < 1.0  # without the outlier term the contradicting bound would win


def test_combine_depths_bounds_dtm_depths_without_a_shadow():
    nan = np.nan
    dtm = Depths(np.array([4.0, 4.0]), np.array([1.2, 1.2]), np.array(["model", "model"], object))
    shadow = Depths(np.array([nan, nan]), np.array([nan, nan]), np.array(["", ""], object),
                    upper_px=np.array([2.0, nan]))
    out = combine_depths(dtm, shadow)
    assert out.depth_px[0] < 3.2 and out.depth_px[1] == 4.0
    assert list(out.source) == ["model", "model"]
    unbounded = combine_depths(dtm, shadow, MeasureConfig(no_shadow_bound=None))
    np.testing.assert_array_equal(unbounded.depth_px, [4.0, 4.0])


def test_prior_centre_comes_from_the_reference_craters_only():
    """40 confident craters at d/D 0.1 and 40 faint ones at 0.04: centred on all 80 the prior sits between them, on
    the reference (confident) ones at 0.1, and a noisy reading is pulled there."""
    diameter = np.full(81, 20.0)
    depth = np.r_[np.full(40, 2.0), np.full(40, 0.8), 3.0]
    readings = Depths(depth, np.r_[np.full(40, 0.3), np.full(40, 0.04), 3.0], np.full(81, "model", object))
    reference = np.r_[np.ones(40, bool), np.zeros(40, bool), False]
    config = DepthPriorConfig(log_sigma=0.28)
    everything = shrink_to_prior(readings, diameter, config)
    confident = shrink_to_prior(readings, diameter, config, reference)
    assert confident.depth_px[80] == pytest.approx(2.0, rel=0.15)
    assert everything.depth_px[80] < 0.8 * confident.depth_px[80]
    np.testing.assert_allclose(confident.depth_px[40:80], 0.8, rtol=0.05)  # precise faint readings stay theirs
    too_few = np.r_[np.ones(5, bool), np.zeros(76, bool)]  # under the prior's minimum: centred on all readings
    np.testing.assert_allclose(shrink_to_prior(readings, diameter, config, too_few).depth_px, everything.depth_px)


def test_prior_centre_follows_the_covariates():
    """Faint craters (covariate 0) at d/D 0.04 and confident ones (covariate 1) at 0.1: with the covariate each
    noisy reading is pulled to its own kind's d/D; without it both go to one site value between them."""
    rng = np.random.default_rng(3)
    diameter = np.full(82, 20.0)
    faint = np.r_[np.zeros(40), np.ones(40), 0.0, 1.0]
    true_ratio = np.where(faint == 0.0, 0.04, 0.1)
    depth = diameter * true_ratio * np.exp(rng.normal(0.0, 0.1, 82))
    depth[80:] = diameter[80:] * 0.07  # two noisy readings halfway between the kinds
    sigma = np.r_[np.full(80, 0.15), np.full(2, 1.0)] * depth
    readings = Depths(depth, sigma, np.full(82, "model", object))
    config = DepthPriorConfig(log_sigma=0.28)
    centre = prior_log_ratio(readings, diameter, config, covariates=faint[:, None])
    assert centre[0] == pytest.approx(np.log(0.04), abs=0.05) and centre[40] == pytest.approx(np.log(0.1), abs=0.05)
    by_kind = shrink_to_prior(readings, diameter, config, covariates=faint[:, None])
    one_centre = shrink_to_prior(readings, diameter, config)
    assert one_centre.depth_px[80] == pytest.approx(one_centre.depth_px[81])
    assert by_kind.depth_px[80] < one_centre.depth_px[80] - 0.1 and by_kind.depth_px[81] > one_centre.depth_px[81] + 0.1
    constant = shrink_to_prior(readings, diameter, config, covariates=np.ones((82, 1)))  # nothing to fit: left out
    np.testing.assert_allclose(constant.depth_px, one_centre.depth_px)


def test_depth_prior_covariates_read_confidence_and_the_shadow_detector():
    fused = pd.DataFrame({"confidence": [0.5, 0.9, 1.0], "detector": ["cnn", "cnn+shadow", "shadow+dem"]})
    covariates = depth_prior_covariates(fused)
    assert covariates.shape == (3, 2)
    assert covariates[0, 0] == pytest.approx(0.0) and covariates[1, 0] == pytest.approx(np.log(9.0))
    assert np.isfinite(covariates[2, 0])  # a confidence of 1 is clipped, not infinite
    np.testing.assert_array_equal(covariates[:, 1], [0.0, 1.0, 1.0])
