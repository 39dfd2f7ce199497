"""Model-based crater depths on resolution-limited DTMs (catalog.detect.depth_fit)."""
from __future__ import annotations

import cv2
import numpy as np
import pytest

from catalog.detect.depth_fit import DepthFitConfig, blur_tables, estimate_psf_sigma, fit_depths
from catalog.detect.measure import rim_to_floor_depths


def _crater_field(circles: np.ndarray, depths: np.ndarray, shape=(400, 400), rim_ratio: float = 0.2) -> np.ndarray:
    """Sharp craters of the model family (parabolic bowl, rim with r^-3 ejecta), heights in pixel units."""
    rows, cols = np.mgrid[0:shape[0], 0:shape[1]].astype(float)
    height = np.zeros(shape)
    for (col, row, diameter), depth in zip(circles, depths):
        rho = np.hypot(cols - col, rows - row) / (diameter / 2.0)
        rim = rim_ratio * depth
        height += np.where(rho <= 1.0, rim - depth * (1.0 - rho ** 2), rim * np.clip(rho, 1.0, None) ** -3.0)
    return height.astype(np.float32)


def _grid_circles(n_side: int, spacing: float, diameters: np.ndarray) -> np.ndarray:
    centres = (np.arange(n_side) + 0.5) * spacing
    cc, rr = np.meshgrid(centres, centres)
    return np.column_stack([cc.ravel() + 0.3, rr.ravel() - 0.2, diameters[: n_side * n_side]])


def test_blur_tables_match_a_2d_gaussian_blur():
    """The tabulated radial blur equals cv2's 2-D Gaussian blur of the rasterised basis."""
    s, rho, _, tab_b = blur_tables()
    radius, i = 40.0, 12  # s[12] = 0.3 radii = 12 px
    bowl = _crater_field(np.array([[150.0, 150.0, 2 * radius]]), np.array([1.0]), (300, 300), rim_ratio=0.0)
    blurred = cv2.GaussianBlur(bowl, (0, 0), s[i] * radius)
    profile = blurred[150, 150:250]
    expected = np.interp(np.arange(100) / radius, rho, tab_b[i])
    np.testing.assert_allclose(profile, expected, atol=0.01)


def test_depth_recovered_through_the_psf_where_rim_to_floor_reads_low():
    rng = np.random.default_rng(0)
    diameters = rng.uniform(12.0, 24.0, 16)
    circles = _grid_circles(4, 90.0, diameters)
    depths = 0.15 * diameters
    psf = 2.5
    dtm = cv2.GaussianBlur(_crater_field(circles, depths, (360, 360)), (0, 0), psf)
    dtm += rng.normal(0.0, 0.02, dtm.shape).astype(np.float32)
    fit = fit_depths(dtm, circles, DepthFitConfig(psf_sigma_px=psf))
    assert fit.ok.all()
    np.testing.assert_allclose(fit.depth, depths, rtol=0.08)
    assert np.median(np.abs(fit.depth / depths - 1.0)) < 0.04
    rim = rim_to_floor_depths(dtm, circles)
    assert np.nanmedian(rim.depth_px / depths) < 0.8  # the resolution-limited reading the fit corrects


def test_psf_estimated_from_the_craters():
    rng = np.random.default_rng(1)
    diameters = rng.uniform(10.0, 30.0, 49)
    circles = _grid_circles(7, 60.0, diameters)
    dtm = cv2.GaussianBlur(_crater_field(circles, 0.2 * diameters, (420, 420)), (0, 0), 2.0)
    dtm += rng.normal(0.0, 0.02, dtm.shape).astype(np.float32)
    assert estimate_psf_sigma(dtm, circles) == pytest.approx(2.0, abs=0.5)
    assert estimate_psf_sigma(dtm, circles[:5]) is None  # too few craters to tell
    # all 49 craters are used by default; a cap subsamples them (here below the 30 needed)
    assert estimate_psf_sigma(dtm, circles, DepthFitConfig(psf_max_craters=20)) is None
    fit = fit_depths(dtm, circles)  # psf_sigma_px None: estimated
    assert fit.psf_sigma_px == pytest.approx(2.0, abs=0.5)
    assert np.median(np.abs(fit.depth / (0.2 * diameters) - 1.0)) < 0.1
    subset, few = circles[::2], DepthFitConfig(psf_min_craters=20)  # the PSF may come from some craters only
    from_subset = fit_depths(dtm, circles, few, psf_circles=subset).psf_sigma_px
    assert from_subset == estimate_psf_sigma(dtm, subset, few) == pytest.approx(2.0, abs=0.5)
    fallback = fit_depths(dtm, circles, psf_circles=circles[:5]).psf_sigma_px  # too few: from all the craters
    assert fallback == estimate_psf_sigma(dtm, circles)


def test_sigma_covers_the_noise():
    """With white noise the (correlated-noise) inflated sigma is conservative: >= 90 % of errors within 2 sigma."""
    rng = np.random.default_rng(2)
    diameters = np.full(36, 16.0)
    circles = _grid_circles(6, 60.0, diameters)
    depths = rng.uniform(1.0, 3.0, 36)
    dtm = cv2.GaussianBlur(_crater_field(circles, depths, (360, 360)), (0, 0), 2.0)
    dtm += rng.normal(0.0, 0.3, dtm.shape).astype(np.float32)
    fit = fit_depths(dtm, circles, DepthFitConfig(psf_sigma_px=2.0))
    ok = fit.ok
    assert ok.mean() > 0.8
    assert np.mean(np.abs(fit.depth[ok] - depths[ok]) <= 2.0 * fit.sigma_depth[ok]) >= 0.9
    assert np.all(fit.sigma_depth[ok] > 0)


def test_unfittable_craters_are_nan_and_bad_input_raises():
    dtm = _crater_field(np.array([[50.0, 50.0, 20.0]]), np.array([3.0]), (100, 100))
    dtm[0:5, :] = np.nan
    circles = np.array([[50.0, 50.0, 20.0],   # fine
                        [50.0, 8.0, 20.0],    # grid reaches nodata
                        [98.0, 50.0, 20.0],   # grid leaves the raster
                        [50.0, 50.0, 3.0]])   # smaller than min_diameter_px
    fit = fit_depths(dtm, circles, DepthFitConfig(psf_sigma_px=0.0))
    assert fit.depth[0] == pytest.approx(3.0, rel=0.05)
    assert list(fit.ok) == [True, False, False, False] and np.isnan(fit.depth[1:]).all()
    assert fit_depths(dtm, np.zeros((0, 3)), DepthFitConfig(psf_sigma_px=0.0)).depth.shape == (0,)
    with pytest.raises(ValueError, match="height"):
        fit_depths(np.zeros(10), circles)
