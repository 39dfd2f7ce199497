"""DEM detector: scale space + rim fit on metre-scale tiles and on anisotropic (equirectangular) pixels."""
from __future__ import annotations

import numpy as np
import pytest

from catalog.detect.classical_dem import detect_dem_craters, fill_nodata, fresh_depth_ratio
from catalog.detect.eval_terrain import crater_relief
from catalog.detect.matching import match_detections, matched_errors
from catalog.detect.measure import dtm_depths
from catalog.detect.rim import fit_rims


def test_detects_degraded_craters_on_eval_tile(small_tile):
    found = detect_dem_craters(small_tile.height / small_tile.res_m)
    truth = small_tile.craters
    keep = ((truth["diameter_px"] >= 10) & (truth["depth_ratio"] >= 0.05)).to_numpy()
    det = found[["image_col_px", "image_row_px", "image_diameter_px"]].to_numpy()
    res = match_detections(det, found["confidence"].to_numpy(), truth[["col_px", "row_px", "diameter_px"]].to_numpy())
    assert res.truth_matched[keep].mean() >= 0.8
    big = det[:, 2] >= 10
    assert res.det_tp[big].mean() >= 0.85
    errors = matched_errors(det, truth[["col_px", "row_px", "diameter_px"]].to_numpy(), res)
    assert np.median(np.abs(errors["diameter_error_rel"])) < 0.06


def test_rim_fit_and_depth_on_isolated_crater():
    height = np.zeros((160, 160), np.float32)
    patch = crater_relief(radius_px=20.0, depth=8.0, rim=1.6, diffusion_px=0.0)
    half = patch.shape[0] // 2
    height[80 - half:80 + half + 1, 80 - half:80 + half + 1] += patch
    fit = fit_rims(height, np.array([[84.0, 77.0, 34.0]]))  # off-centre, too-small guess
    assert fit.ok[0]
    assert fit.col[0] == pytest.approx(80.0, abs=0.5) and fit.row[0] == pytest.approx(80.0, abs=0.5)
    assert fit.diameter_px[0] == pytest.approx(40.0, rel=0.05)
    depth = dtm_depths(height, np.array([[80.0, 80.0, 40.0]]))
    assert depth.depth_px[0] == pytest.approx(8.0, rel=0.05)


def test_anisotropic_pixels_recover_ground_circle():
    """A crater on a grid whose pixels are half as wide as tall appears twice as wide in columns."""
    x_scale = np.full(200, 0.5)
    rows, cols = np.mgrid[0:200, 0:300].astype(np.float32)
    r = np.hypot((cols - 150) * 0.5, rows - 100) / 15.0  # ground radius 15 px (pixel heights)
    height = np.where(r <= 1, 0.6 * 6.0 - 6.0 * (1 - r ** 2), 0.6 * 6.0 / np.maximum(r, 1) ** 3).astype(np.float32)
    found = detect_dem_craters(height, x_scale=x_scale)
    best = found.iloc[int(np.argmax(found["confidence"]))]
    assert best["image_col_px"] == pytest.approx(150, abs=1.0) and best["image_row_px"] == pytest.approx(100, abs=1.0)
    assert best["image_diameter_px"] == pytest.approx(30.0, rel=0.08)


def test_fresh_depth_law_and_nodata():
    assert fresh_depth_ratio(1000.0) == pytest.approx(0.2)
    assert fresh_depth_ratio(100e3) == pytest.approx(1.044 * 100 ** 0.301 / 100)
    with pytest.raises(ValueError, match="^dem.tif: no valid"):
        fill_nodata(np.full((8, 8), np.nan), "dem.tif")
    assert len(detect_dem_craters(np.zeros((64, 64), np.float32))) == 0
