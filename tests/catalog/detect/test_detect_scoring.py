"""Evaluation scoring: don't-care handling, 3-D centres, and the eval terrain generator."""
from __future__ import annotations

import numpy as np
import pytest

from catalog.detect.eval_terrain import EvalTerrainConfig, make_eval_terrain
from catalog.detect.matching import match_detections
from catalog.detect.scoring import score_scene, summarize


def test_dont_care_truth_and_small_detections():
    truth = np.array([[0.0, 0.0, 20.0], [100.0, 0.0, 9.0]])        # second one is under the 10 px cut
    det = np.array([[0.0, 0.0, 21.0], [100.0, 0.0, 10.0], [300.0, 0.0, 12.0], [500.0, 0.0, 5.0]])
    s = score_scene(det, np.ones(4), truth, truth[:, 2] >= 10, det[:, 2] >= 10, det_depth=np.array([4.0, 1, 1, 1]),
                    truth_depth=np.array([5.0, 1.0]))
    out = summarize([s])
    # kept: det 0 (hit), det 2 (false alarm); det 1 matched a don't-care crater; det 3 too small
    assert (out["n_det"], out["n_tp"], out["n_truth"]) == (2, 1, 1)
    assert out["precision"] == 0.5 and out["recall"] == 1.0
    assert out["depth_error_rel_median"] == pytest.approx(-0.2)
    assert out["box_f1"] == pytest.approx(2 / 3)


def test_stricter_protocols_for_truth_missing_below_the_size_cut():
    """A labelled 8.4 px crater found at 7.2 px counts as found only by the don't-care rule; a 9 px detection of
    nothing labelled is a false alarm under all three; a 6 px detection of nothing is one only with every
    detection scored."""
    truth = np.array([[0.0, 0.0, 8.4], [200.0, 0.0, 20.0]])
    det = np.array([[0.0, 0.0, 7.2], [200.0, 0.0, 21.0], [400.0, 0.0, 9.0], [600.0, 0.0, 6.0]])
    keep_t, keep_d = truth[:, 2] >= 8, det[:, 2] >= 8

    def scores(protocol):
        out = summarize([score_scene(det, np.ones(4), truth, keep_t, keep_d, protocol=protocol)])
        return out["n_det"], out["n_tp"], out["recall"]
    assert scores("dont_care") == (2, 1, 1.0)
    assert scores("size_cut_both") == (2, 1, 0.5)
    assert scores("every_detection") == (4, 2, 1.0)
    with pytest.raises(ValueError, match="protocol"):
        score_scene(det, np.ones(4), truth, keep_t, keep_d, protocol="lenient")


def test_three_d_centres_match_across_the_grid_seam():
    radius = 1000.0
    lon = np.radians([359.9, 0.05])  # on either side of lon 0
    centres = np.column_stack([radius * np.cos(lon), radius * np.sin(lon), np.zeros(2)])
    res = match_detections(np.column_stack([centres[:1], [12.0]]), [1.0], np.column_stack([centres[1:], [12.0]]))
    assert res.det_tp[0]  # 2.6 px apart on the sphere although 1440 columns apart on the grid


def test_eval_terrain_is_deterministic_and_consistent():
    config = EvalTerrainConfig(size_px=256, d_max_px=40.0)
    a, b = make_eval_terrain(config, seed=5), make_eval_terrain(config, seed=5)
    np.testing.assert_array_equal(a.height, b.height)
    assert a.craters.equals(b.craters)
    c = a.craters
    assert (c["diameter_px"] > 0).all() and c["col_px"].between(0, 255).all()
    assert (c["depth_ratio"] <= config.depth_ratio_fresh + 1e-6).all()
    assert c["x_m"].abs().max() <= 64.0
    assert not np.array_equal(a.height, make_eval_terrain(config, seed=6).height)
