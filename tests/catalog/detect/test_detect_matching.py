"""Matching rule and scores."""
from __future__ import annotations

import numpy as np
import pytest

from catalog.detect.matching import (MatchConfig, match_detections, matched_errors, precision_recall_f1,
                                     scores_by_diameter)


def test_circle_rule_tolerances_and_floor():
    truth = np.array([[100.0, 100.0, 40.0], [300.0, 300.0, 4.0]])
    det = np.array([
        [109.0, 100.0, 40.0],   # offset 9 <= 10: match
        [300.0, 301.4, 5.4],    # small crater: offset 1.4, dD 1.4 within the 1.5 px floor
        [500.0, 500.0, 10.0],   # nothing there
    ])
    res = match_detections(det, np.array([0.9, 0.8, 0.7]), truth)
    assert res.det_tp.tolist() == [True, True, False]
    assert res.det_truth_index.tolist() == [0, 1, -1]
    assert res.truth_matched.all()
    off = match_detections(np.array([[111.0, 100.0, 40.0], [100.0, 100.0, 51.0]]), np.ones(2), truth[:1])
    assert not off.det_tp.any()  # offset 11 > 10, dD 11 > 10


def test_greedy_by_confidence_each_truth_once():
    truth = np.array([[50.0, 50.0, 20.0]])
    det = np.array([[52.0, 50.0, 20.0], [50.0, 50.0, 20.0]])
    res = match_detections(det, np.array([0.9, 0.5]), truth)
    assert res.det_tp.tolist() == [True, False]  # the confident one wins even though the other is closer
    s = precision_recall_f1(res)
    assert (s.n_tp, s.precision, s.recall) == (1, 0.5, 1.0)
    assert s.f1 == pytest.approx(2 / 3)


def test_box_rule_iou():
    truth = np.array([[0.0, 0.0, 10.0]])
    cfg = MatchConfig(rule="box")
    assert match_detections(np.array([[1.0, 0.0, 10.0]]), [1.0], truth, cfg).det_tp[0]      # IoU 0.82
    assert not match_detections(np.array([[4.0, 0.0, 10.0]]), [1.0], truth, cfg).det_tp[0]  # IoU 0.43


def test_random_matches_agree_with_brute_force():
    rng = np.random.default_rng(0)
    truth = np.column_stack([rng.uniform(0, 200, 300), rng.uniform(0, 200, 300), rng.uniform(3, 30, 300)])
    det = truth[rng.permutation(300)[:200]] + rng.normal(0, 1.5, (200, 3))
    det[:, 2] = np.abs(det[:, 2]) + 1
    conf = rng.uniform(size=200)
    res = match_detections(det, conf, truth)
    taken = np.zeros(300, bool)
    for i in np.argsort(-conf, kind="stable"):  # brute force over all truths
        tol = np.maximum(0.25 * truth[:, 2], 1.5)
        ok = (np.hypot(*(truth[:, :2] - det[i, :2]).T) <= tol) & (np.abs(truth[:, 2] - det[i, 2]) <= tol) & ~taken
        assert ok.any() == (res.det_truth_index[i] >= 0)
        if ok.any():
            taken[res.det_truth_index[i]] = True
            assert ok[res.det_truth_index[i]]


def test_bins_and_errors():
    truth = np.array([[0.0, 0.0, 10.0], [100.0, 0.0, 50.0]])
    det = np.array([[1.0, 0.0, 11.0], [200.0, 0.0, 60.0]])
    res = match_detections(det, [1.0, 1.0], truth)
    table = scores_by_diameter(res, det[:, 2], truth[:, 2], [8, 20, 100])
    assert table["recall"].tolist() == [1.0, 0.0]
    assert table["precision"].tolist() == [1.0, 0.0]
    err = matched_errors(det, truth, res)
    assert err["diameter_error_rel"].tolist() == pytest.approx([0.1])
    assert err["centre_offset_rel"].tolist() == pytest.approx([0.1])


def test_bad_input():
    with pytest.raises(ValueError, match="^det"):
        match_detections(np.ones((2, 2)), [1, 1], np.ones((1, 3)))
    with pytest.raises(ValueError, match="^confidence"):
        match_detections(np.ones((2, 3)), [1], np.ones((1, 3)))
    empty = match_detections(np.zeros((0, 3)), [], np.ones((2, 3)))
    assert precision_recall_f1(empty).recall == 0.0
