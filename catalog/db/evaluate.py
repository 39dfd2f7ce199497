"""Score a crater catalog against a truth table (synthetic sites): P/R/F1 overall and by diameter,
and the position / diameter / depth errors of the matches. Everything in metres of the site CRS."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from catalog.detect.matching import MatchConfig, match_detections, scores_by_diameter


@dataclass(frozen=True)
class TruthComparison:
    """``scores``: precision/recall/f1 and counts for craters >= min_diameter_m; ``by_diameter``: the same
    per bin; ``errors``: one row per match (position_error_m, its signed components dx_m / dy_m = catalogue
    minus truth, diameter_error_rel, depth_error_m, the true diameter_m, and the catalogue's sigma_xy_m and
    source where it has them)."""

    scores: dict[str, float]
    by_diameter: pd.DataFrame
    errors: pd.DataFrame


def compare_to_truth(catalog: pd.DataFrame, truth: pd.DataFrame, min_diameter_m: float,
                     bin_edges_m: np.ndarray, match: MatchConfig = MatchConfig()) -> TruthComparison:
    """Greedy circle matching (``catalog.detect.matching``, tolerances relative to the true D, floor in m).

    True craters below ``min_diameter_m / 2`` are left out of the matching; rates count only craters
    (true or catalogued) of at least ``min_diameter_m``, so the edge bin is not biased by size errors.
    """
    truth = truth[truth.diameter_m >= min_diameter_m / 2].reset_index(drop=True)
    det = catalog[["x_m", "y_m", "diameter_m"]].to_numpy(float)
    conf = catalog["confidence"].to_numpy(float) if "confidence" in catalog else np.ones(len(catalog))
    result = match_detections(det, conf, truth[["x_m", "y_m", "diameter_m"]].to_numpy(float), match)
    big_det = det[:, 2] >= min_diameter_m
    big_truth = truth.diameter_m.to_numpy() >= min_diameter_m
    n_tp, n_det = int(result.det_tp[big_det].sum()), int(big_det.sum())
    n_found, n_truth = int(result.truth_matched[big_truth].sum()), int(big_truth.sum())
    precision = n_tp / n_det if n_det else 0.0
    recall = n_found / n_truth if n_truth else 0.0
    f1 = 2 * precision * recall / (precision + recall) if precision + recall else 0.0
    scores = {"precision": precision, "recall": recall, "f1": f1, "n_catalog": n_det, "n_truth": n_truth,
              "min_diameter_m": float(min_diameter_m)}
    by_diameter = scores_by_diameter(result, det[:, 2], truth.diameter_m.to_numpy(), bin_edges_m)
    i = np.flatnonzero(result.det_tp)
    j = result.det_truth_index[i]
    t = truth.iloc[j]
    dx, dy = det[i, 0] - t.x_m.to_numpy(), det[i, 1] - t.y_m.to_numpy()
    errors = pd.DataFrame({
        "position_error_m": np.hypot(dx, dy), "dx_m": dx, "dy_m": dy,
        "diameter_error_rel": (det[i, 2] - t.diameter_m.to_numpy()) / t.diameter_m.to_numpy(),
        "depth_error_m": (catalog["depth_m"].to_numpy(float)[i] - t.depth_m.to_numpy(float))
        if "depth_m" in catalog and "depth_m" in truth else np.full(len(i), np.nan),
        "diameter_m": t.diameter_m.to_numpy(),
    })
    for column in ("sigma_xy_m", "source"):
        if column in catalog:
            errors[column] = catalog[column].to_numpy()[i]
    return TruthComparison(scores, by_diameter, errors)
