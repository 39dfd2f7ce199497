"""Validation scoring: the size cut, confidence cut and don't-care craters are counted as documented."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from catalog.detect.cnn.sources import Source
from catalog.detect.cnn.validate import Matched, match_source, scores


def _frame(rows: list[tuple[float, float, float, float]]) -> pd.DataFrame:
    return pd.DataFrame(rows, columns=["image_col_px", "image_row_px", "image_diameter_px", "confidence"])


def test_scores_with_cuts_and_ignored_craters() -> None:
    source = Source(name="t", image=np.zeros((10, 10), np.float32), kind="sim",
                    craters=np.array([[10, 10, 10], [50, 50, 20], [90, 90, 7.5]], np.float32),
                    ignored=np.array([[150, 150, 12]], np.float32))
    det = _frame([(10.5, 10, 10, 0.9),     # hit
                  (90, 90, 8.2, 0.8),      # hits the 7.5 px crater: neither a miss nor a false alarm below 8 px
                  (150, 151, 12, 0.7),     # on a don't-care crater: not counted
                  (200, 200, 30, 0.6),     # false alarm
                  (50, 50, 19, 0.3)])      # hit, but only below a 0.5 confidence cut
    m = match_source(det, source)
    all_ = scores(m)
    assert (all_["n_det"], all_["n_truth"]) == (4, 2)
    assert all_["precision"] == pytest.approx(3 / 4) and all_["recall"] == pytest.approx(1.0)
    cut = scores(m, min_confidence=0.5)
    assert cut["precision"] == pytest.approx(2 / 3) and cut["recall"] == pytest.approx(0.5)
    first_bin = cut["bins"][0]
    assert (first_bin["d_min"], first_bin["n_truth"], first_bin["n_det"]) == (8.0, 1, 2)


def test_pool_offsets_truth_indices() -> None:
    a = Matched(np.array([[0, 0, 10, 0.9]]), np.array([0]), np.array([10.0]), np.array([True]))
    b = Matched(np.array([[0, 0, 10, 0.9]]), np.array([0]), np.array([10.0, 12.0]), np.array([True, True]))
    pooled = Matched.pool([a, b])
    assert pooled.det_truth.tolist() == [0, 1]
    assert scores(pooled)["recall"] == pytest.approx(2 / 3)
