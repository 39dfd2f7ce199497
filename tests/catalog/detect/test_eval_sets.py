"""Evaluation truth of the sim sites: visible-truth selection and the truth overlay picture."""
from __future__ import annotations

import cv2
import numpy as np
import pandas as pd
import pytest

from catalog.detect.cnn import synthetic
from catalog.detect.cnn.detector import native_bfloat16
from catalog.detect.cnn.synthetic import SynthConfig, positive_craters
from catalog.detect.eval_sets import Scene, VisibleTruth, sim_truth
from catalog.detect.evaluate import SPEED_VARIANTS, measure_speed, write_score_overlay, write_truth_overlay


def _craters() -> pd.DataFrame:
    """Five craters at 0.5 m/px: visible, too small, too shallow, obliterated, and unmeasured (NaN) but deep."""
    return pd.DataFrame({
        "x_m": [0.0, 10.0, 20.0, 30.0, 40.0], "y_m": [0.0, 0.0, 0.0, 0.0, 0.0],
        "diameter_m": [10.0, 4.0, 10.0, 10.0, 10.0], "depth_m": [1.5, 0.6, 0.6, 1.5, 1.2],
        "apparent_depth_m": [1.4, 0.6, 0.4, 1.5, np.nan], "apparent_diameter_m": [10.2, 4.0, 10.5, 10.0, np.nan],
        "obliterated": [False, False, False, True, False],
    })


def test_visible_truth_drops_small_shallow_and_obliterated_craters():
    truth, depth_px, visible = sim_truth(_craters(), x_west_m=-50.0, y_north_m=50.0, res_m=0.5)
    assert visible.tolist() == [True, False, False, False, True]     # NaN apparent depth: the formed one counts
    np.testing.assert_allclose(truth[0], [99.5, 99.5, 20.0])          # pixel centres, formed crest diameter
    np.testing.assert_allclose(depth_px, [2.8, 1.2, 0.8, 3.0, 2.4])              # apparent, else formed
    _, _, loose = sim_truth(_craters(), -50.0, 50.0, 0.5, VisibleTruth(min_apparent_depth_ratio=0.0,
                                                                         drop_obliterated=False))
    assert loose.tolist() == [True, False, True, True, True]


def test_truth_overlay_marks_scored_and_dropped_craters(tmp_path):
    truth, _, visible = sim_truth(_craters(), -50.0, 50.0, 0.5)
    scene = Scene(name="t", resolution_m=0.5, truth=truth, truth_keep=visible, min_det_px=10.0,
                  image=np.full((200, 200), 100, np.uint8), extra_truth_keep={"all": truth[:, 2] >= 10.0})
    path = tmp_path / "overlay.png"
    write_truth_overlay(scene, path, scale=1)
    png = cv2.imread(str(path))
    assert png.shape == (200, 200, 3)
    # crater 0 (scored) is drawn green, crater 2 (too shallow, dropped) red; each circle passes 10 px left of it
    assert png[100, 90, 1] > 150 > png[100, 90, 2]
    assert png[100, 130, 2] > 150 > png[100, 130, 1]


def test_score_overlay_colours_found_small_found_missed_and_false(tmp_path):
    """Labels at columns 40 / 100 / 160 (20 px): found by a 20 px detection (green), by a 16 px one only,
    under the 18 px cut (cyan), not at all (red); a 20 px detection of nothing at row 160 (yellow)."""
    truth = np.array([[40.0, 60.0, 20.0], [100.0, 60.0, 20.0], [160.0, 60.0, 20.0]])
    scene = Scene(name="t", resolution_m=0.5, truth=truth, truth_keep=np.ones(3, bool), min_det_px=18.0,
                  image=np.full((200, 200), 100, np.uint8))
    found = pd.DataFrame({"image_col_px": [40.0, 100.0, 100.0], "image_row_px": [60.0, 60.0, 160.0],
                          "image_diameter_px": [20.0, 16.0, 20.0], "confidence": [0.9, 0.8, 0.7]})
    path = tmp_path / "scores.png"
    write_score_overlay(scene, found, path, scale=1)
    png = cv2.imread(str(path)).astype(int)          # BGR; each circle passes 10 px left of its centre
    green, cyan, red, yellow = png[60, 30], png[60, 90], png[60, 150], png[160, 90]
    assert green[1] > 150 and green[0] < 150 and green[2] < 150
    assert cyan[0] > 150 and cyan[1] > 150 and cyan[2] < 150
    assert red[2] > 150 and red[1] < 150
    assert yellow[1] > 150 and yellow[2] > 150 and yellow[0] < 150


def test_synthetic_training_labels_follow_the_chosen_rule(monkeypatch):
    """The "apparent" rule (the default) makes the evaluation's visible craters (size cut aside) the training
    positives; the cache names differ by rule and change when the rendering code does."""

    craters = _craters().assign(degradation=[0.2, 0.3, 0.5, 0.4, 0.9])
    degradation = SynthConfig(label_rule="degradation")
    assert positive_craters(craters, degradation).tolist() == [True, True, True, True, False]
    assert positive_craters(craters, SynthConfig()).tolist() == [True, True, False, False, True]   # no size cut
    key = SynthConfig().key()
    assert key != degradation.key() and SynthConfig().key() == key
    with monkeypatch.context() as patched:     # an edited renderer names new cache files
        patched.setattr(synthetic, "source_digest", lambda module: f"edited {module}")
        assert SynthConfig().key() != key
    with pytest.raises(ValueError, match="label_rule"):
        SynthConfig(label_rule="visible")


def test_speed_record_names_the_variants_and_the_cnn_precision():
    """The speed section times every variant on a small sim image and says whether the CNN ran in bfloat16."""
    record = measure_speed(size_px=256, repeats=1)
    assert record["image_px"] == [256, 256]
    assert set(record["variants"]) == set(SPEED_VARIANTS)
    assert all(v["mpx_per_s"] > 0 and v["wall_s_median"] > 0 for v in record["variants"].values())
    assert record["mpx_per_s"] == record["variants"]["fused"]["mpx_per_s"]
    assert record["cnn_bfloat16"] is native_bfloat16()


def test_target_values_follow_section_paths_and_diameter_bins():
    from catalog.detect.evaluate import TARGETS, target_value
    section = {"f1": 0.7, "by_diameter_px": [{"d_min": 8.0, "d_max": 12.0, "recall": 0.4},
                                             {"d_min": 12.0, "d_max": 16.0, "recall": 0.9}]}
    report = {"nac_fused": {"f1": 0.8, "by_diameter_px": [], "protocols": {"size_cut_both": section}}}
    assert target_value(report, "nac_fused", "f1") == 0.8
    assert target_value(report, "nac_fused/protocols/size_cut_both", "f1") == 0.7
    assert target_value(report, "nac_fused/protocols/size_cut_both", "recall@8-12") == 0.4
    assert target_value(report, "nac_fused", "recall@8-12") is None          # bin absent
    assert target_value(report, "lola_dem", "recall") is None                # section not run
    assert all(target_value({}, s, k) is None for s, k, _, _ in TARGETS)
