"""Circle IoU / NMS, pixel grids (equirectangular anisotropy, wrap) and fusion."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from affine import Affine
from rasterio.transform import from_origin

from catalog.crs import MOON_RADIUS_M, site_crs
from catalog.detect.circles import circle_iou, nms_groups, overlapping_pairs
from catalog.detect.fusion import FusionConfig, fuse
from catalog.detect.grid import PixelGrid


def test_circle_iou_analytic():
    a = np.array([0.0, 0.0, 2.0])
    assert circle_iou(a, a) == pytest.approx(1.0)
    assert circle_iou(a, [5.0, 0.0, 2.0]) == 0.0
    assert circle_iou(a, [0.0, 0.0, 4.0]) == pytest.approx(0.25)  # nested: area ratio
    # two unit circles one radius apart: lens area 2*pi/3 - sqrt(3)/2
    lens = 2 * np.pi / 3 - np.sqrt(3) / 2
    assert circle_iou(a, [1.0, 0.0, 2.0]) == pytest.approx(lens / (2 * np.pi - lens))


def test_nms_groups_keeps_best_and_lists_members():
    circles = np.array([[0, 0, 10], [1, 0, 10], [50, 50, 10], [0.5, 0, 30]], float)
    groups = nms_groups(circles, np.array([0.5, 0.9, 0.7, 0.8]), 0.5)
    assert [g[0] for g in groups] == [1, 3, 2]
    assert sorted(groups[0].tolist()) == [0, 1]  # the 30 px circle overlaps them with IoU ~0.11 only


def test_overlapping_pairs_finds_every_pair_a_brute_force_search_finds():
    rng = np.random.default_rng(3)
    circles = np.column_stack([rng.uniform(0, 100, 300), rng.uniform(0, 100, 300), rng.lognormal(2.5, 0.7, 300)])
    iou = circle_iou(circles[:, None, :], circles[None, :, :])
    for threshold in (0.3, 0.6):
        i, j = overlapping_pairs(circles, threshold)
        want_i, want_j = np.nonzero((iou >= threshold) & ~np.eye(len(circles), dtype=bool))
        assert len(want_i) > 20
        np.testing.assert_array_equal(i, want_i)
        np.testing.assert_array_equal(j, want_j)


def test_fusion_joins_the_crater_of_largest_iou_even_beyond_the_larger_radius():
    """Equal circles 1.05 radii apart (IoU 0.22) fuse from iou 0.2 down; a circle overlapping two craters (IoU
    0.13 and 0.18) joins the one it overlaps most; a huge crater elsewhere changes nothing."""
    shadow = pd.DataFrame({"image_col_px": [0.0, 30.0, 500.0], "image_row_px": [0.0, 0.0, 500.0],
                           "image_diameter_px": [20.0, 20.0, 600.0], "confidence": [0.9, 0.9, 0.9]})
    dem = pd.DataFrame({"image_col_px": [10.5, 16.0], "image_row_px": [0.0, 0.0], "image_diameter_px": [20.0, 30.0],
                        "confidence": [0.8, 0.8]})
    iou = circle_iou(shadow.to_numpy(float)[:2, None, :3], dem.to_numpy(float)[None, :, :3])
    assert 0.2 < iou[0, 0] < 0.25 and 0.1 < iou[0, 1] < iou[1, 1] < 0.2
    out = fuse({"shadow": shadow, "dem": dem}, FusionConfig(iou=0.1))
    assert sorted(out["detector"]) == ["shadow", "shadow+dem", "shadow+dem"]
    merged = out[out["detector"] == "shadow+dem"].sort_values("image_col_px")
    np.testing.assert_allclose(merged["image_col_px"], [0.0, 30.0])  # 10.5 joined the first, 16 the second
    assert len(fuse({"shadow": shadow, "dem": dem}, FusionConfig(iou=0.2))) == 4  # only 10.5 joins
    assert len(fuse({"shadow": shadow, "dem": dem}, FusionConfig(iou=0.3))) == 5


def test_grid_equirectangular_and_site():
    deg = 0.25
    geographic = PixelGrid.build((720, 1440), transform=Affine(deg, 0, 0, 0, -deg, 90), crs="IAU_2015:30100")
    lat = 90 - (np.arange(720) + 0.5) * deg
    np.testing.assert_allclose(geographic.x_scale, np.cos(np.radians(lat)), atol=1e-9)
    assert geographic.wraps
    assert geographic.resolution_m == pytest.approx(np.radians(deg) * MOON_RADIUS_M)
    assert not geographic.searchable_rows()[0] and geographic.searchable_rows()[360]
    site = PixelGrid.build((100, 100), transform=from_origin(-25, 25, 0.5, 0.5), crs=site_crs(177.6, -45.4))
    assert site.x_scale is None and not site.wraps and site.resolution_m == pytest.approx(0.5, rel=1e-6)
    lon, lat = site.to_lonlat(np.array([49.5]), np.array([49.5]))  # the site centre
    assert lon[0] == pytest.approx(177.6, abs=1e-6) and lat[0] == pytest.approx(-45.4, abs=1e-6)
    with pytest.raises(ValueError, match="^resolution_m"):
        PixelGrid.build((100, 100), resolution_m=2.0, transform=from_origin(-25, 25, 0.5, 0.5),
                        crs=site_crs(177.6, -45.4))
    with pytest.raises(ValueError, match="^resolution_m"):
        PixelGrid.build((100, 100))


def test_fusion_agreement_and_provenance():
    cnn = pd.DataFrame({"image_col_px": [10.0, 100.0], "image_row_px": [10.0, 100.0],
                        "image_diameter_px": [20.0, 12.0], "confidence": [0.6, 0.5]})
    dem = pd.DataFrame({"image_col_px": [11.0], "image_row_px": [10.0], "image_diameter_px": [21.0],
                        "confidence": [0.5], "depth_px": [3.0], "sigma_xy_px": [0.2], "sigma_diameter_px": [0.3]})
    out = fuse({"cnn": cnn, "dem": dem}).set_index("detector")
    assert set(out.index) == {"cnn+dem", "cnn"}
    both = out.loc["cnn+dem"]
    assert both["confidence"] == pytest.approx(1 - 0.4 * 0.5)  # agreement raises it above either
    assert both["image_col_px"] == 10.0 and both["depth_px"] == 3.0  # CNN circle, the DEM's measurement
    by_sigma = fuse({"cnn": cnn, "dem": dem}, FusionConfig(geometry_priority=())).set_index("detector")
    assert by_sigma.loc["cnn+dem", "image_col_px"] == 11.0  # without priority: the smaller sigma (DEM rim fit)
    assert np.isnan(out.loc["cnn", "depth_px"])
    with pytest.raises(ValueError, match="^tables"):
        fuse({"hough": cnn})
    assert len(fuse({"cnn": cnn.iloc[:0]})) == 0


def test_fusion_drops_weak_unconfirmed_classical_detections_when_the_cnn_ran():
    cnn = pd.DataFrame({"image_col_px": [10.0], "image_row_px": [10.0], "image_diameter_px": [20.0],
                        "confidence": [0.9]})
    shadow = pd.DataFrame({"image_col_px": [10.0, 200.0, 300.0], "image_row_px": [10.0, 200.0, 300.0],
                           "image_diameter_px": [20.0, 15.0, 15.0], "confidence": [0.2, 0.3, 0.7]})
    assert list(fuse({"cnn": cnn, "shadow": shadow})["detector"]) == ["cnn+shadow"]  # default: CNN must confirm
    out = fuse({"cnn": cnn, "shadow": shadow}, FusionConfig(shadow_solo_min_confidence=0.5))
    assert sorted(out["detector"]) == ["cnn+shadow", "shadow"]
    assert out.loc[out["detector"] == "shadow", "confidence"].item() == 0.7
    assert len(fuse({"shadow": shadow})) == 3  # classical-only runs keep everything
    dem = shadow.assign(image_col_px=shadow["image_col_px"] + 500.0)  # DEM-only craters next to image ones
    out = fuse({"shadow": shadow, "dem": dem})
    assert (out["detector"] == "shadow").sum() == 3 and (out["detector"] == "dem").sum() == 1


def test_fusion_never_merges_two_detections_of_one_detector_and_gates_weak_cnn_ones():
    # two overlapping CNN craters (IoU ~0.5) and a shadow detection over the first: three inputs, two craters
    cnn = pd.DataFrame({"image_col_px": [50.0, 54.0], "image_row_px": [50.0, 50.0],
                        "image_diameter_px": [20.0, 20.0], "confidence": [0.9, 0.8]})
    shadow = pd.DataFrame({"image_col_px": [51.0], "image_row_px": [50.0], "image_diameter_px": [22.0],
                           "confidence": [0.6]})
    out = fuse({"cnn": cnn, "shadow": shadow})
    assert sorted(out["detector"]) == ["cnn", "cnn+shadow"]
    assert out.loc[out["detector"] == "cnn+shadow", "image_col_px"].item() == 50.0  # CNN circle before shadow
    weak = cnn.assign(confidence=[0.2, 0.2])  # under cnn_solo_min_confidence: kept only where confirmed
    assert list(fuse({"cnn": weak, "shadow": shadow})["detector"]) == ["cnn+shadow"]
