"""Matching detected craters to true craters, and the scores built on the matches.

All quantities are in one raster's pixel frame: ``col, row`` centre and diameter ``D`` in
pixels (any common unit works as long as the floors are given in it). For curved frames (a global
DEM) the circle rule also takes 3-D centres ``x, y, z, D`` (e.g. on a sphere scaled to pixels).

Rule ``"circle"`` (the project's acceptance rule): a detection matches an unmatched true
crater when the centre offset is <= ``tol * D_true`` and ``|D_det - D_true| <= tol * D_true``,
both tolerances floored at ``floor_px``. Rule ``"box"``: the axis-aligned bounding squares
overlap with IoU >= ``min_iou``. Both are greedy by detection confidence (highest first); a
detection takes the best-fitting still-unmatched true crater.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class MatchConfig:
    """Matching rule parameters.

    rule: ``"circle"`` (centre and diameter tolerances) or ``"box"`` (bounding-square IoU).
    tol: relative tolerance on centre offset and diameter, as a fraction of the true D (0.25).
    floor_px: absolute floor of both tolerances, pixels (1.5).
    min_iou: IoU threshold of the box rule (0.5).
    """

    rule: str = "circle"
    tol: float = 0.25
    floor_px: float = 1.5
    min_iou: float = 0.5

    def __post_init__(self) -> None:
        if self.rule not in ("circle", "box"):
            raise ValueError(f"rule: expected 'circle' or 'box', got {self.rule!r}")
        if not (0.0 < self.tol < 1.0) or self.floor_px < 0.0 or not (0.0 < self.min_iou <= 1.0):
            raise ValueError(f"MatchConfig: tolerances out of range: {self}")


@dataclass(frozen=True)
class MatchResult:
    """Outcome of :func:`match_detections`.

    det_tp: (n,) bool, detection matched a true crater.
    det_truth_index: (n,) int, index of the matched true crater, -1 when unmatched.
    truth_matched: (m,) bool, true crater matched by some detection.
    """

    det_tp: np.ndarray
    det_truth_index: np.ndarray
    truth_matched: np.ndarray


@dataclass(frozen=True)
class Scores:
    """Counts and rates of one matching: precision = tp / n_det, recall = matched / n_truth."""

    n_det: int
    n_truth: int
    n_tp: int
    precision: float
    recall: float
    f1: float


def _as_circles(array: np.ndarray, name: str) -> np.ndarray:
    out = np.asarray(array, dtype=float)
    if out.size == 0:
        return np.zeros((0, 3))
    if out.ndim != 2 or out.shape[1] not in (3, 4):
        raise ValueError(f"{name}: expected an (n, 3) array of col, row, diameter (or (n, 4) with 3-D centres), "
                         f"got shape {out.shape}")
    if not np.all(np.isfinite(out)) or np.any(out[:, -1] <= 0):
        raise ValueError(f"{name}: centres must be finite and diameters positive")
    return out


def _box_iou(det: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """IoU of the bounding square of one circle ``det`` (3,) with each of ``truth`` (k, 3)."""
    half_d, half_t = det[2] / 2.0, truth[:, 2] / 2.0
    overlap_x = np.minimum(det[0] + half_d, truth[:, 0] + half_t) - np.maximum(det[0] - half_d, truth[:, 0] - half_t)
    overlap_y = np.minimum(det[1] + half_d, truth[:, 1] + half_t) - np.maximum(det[1] - half_d, truth[:, 1] - half_t)
    inter = np.clip(overlap_x, 0.0, None) * np.clip(overlap_y, 0.0, None)
    return inter / (det[2] ** 2 + truth[:, 2] ** 2 - inter)


def _candidate_cost(det: np.ndarray, truth: np.ndarray, config: MatchConfig) -> np.ndarray:
    """Cost of matching ``det`` (3,) to each of ``truth`` (k, 3); inf where the rule rejects."""
    if config.rule == "box":
        iou = _box_iou(det, truth)
        return np.where(iou >= config.min_iou, 1.0 - iou, np.inf)
    tolerance = np.maximum(config.tol * truth[:, -1], config.floor_px)
    offset = np.linalg.norm(truth[:, :-1] - det[:-1], axis=1)
    d_diam = np.abs(truth[:, -1] - det[-1])
    ok = (offset <= tolerance) & (d_diam <= tolerance)
    return np.where(ok, (offset + d_diam) / tolerance, np.inf)


def _search_radius(diameter: float, config: MatchConfig) -> float:
    """Largest centre offset any acceptable true crater can have from a detection of this diameter."""
    if config.rule == "box":
        # IoU >= min_iou needs D_true <= D / min_iou and an offset below the larger side.
        return diameter / config.min_iou + 1e-9
    # |dD| <= max(tol * D_true, floor) bounds D_true; the offset is at most that same tolerance.
    largest_true = max(diameter / (1.0 - config.tol), diameter + config.floor_px)
    return max(config.tol * largest_true, config.floor_px) + 1e-9


def match_detections(det: np.ndarray, confidence: np.ndarray, truth: np.ndarray,
                     config: MatchConfig | None = None) -> MatchResult:
    """Greedily match detections to true craters, highest confidence first.

    ``det`` (n, 3) and ``truth`` (m, 3) hold ``col_px, row_px, diameter_px``; ``confidence`` (n,)
    orders the detections. Each true crater is matched at most once. Returns a :class:`MatchResult`.
    """
    config = config or MatchConfig()
    det = _as_circles(det, "det")
    truth = _as_circles(truth, "truth")
    if det.shape[0] and truth.shape[0] and det.shape[1] != truth.shape[1]:
        raise ValueError(f"truth: centre dimensions differ from det ({truth.shape[1]} vs {det.shape[1]} columns)")
    if config.rule == "box" and max(det.shape[1], truth.shape[1]) != 3:
        raise ValueError("det: the box rule needs 2-D centres (n, 3)")
    confidence = np.asarray(confidence, dtype=float).reshape(-1)
    if confidence.shape[0] != det.shape[0]:
        raise ValueError(f"confidence: expected {det.shape[0]} values, got {confidence.shape[0]}")
    det_truth_index = np.full(det.shape[0], -1, dtype=int)
    truth_matched = np.zeros(truth.shape[0], dtype=bool)
    if det.shape[0] and truth.shape[0]:
        tree = cKDTree(truth[:, :-1])
        for i in np.argsort(-confidence, kind="stable"):
            candidates = np.asarray(tree.query_ball_point(det[i, :-1], _search_radius(det[i, -1], config)), dtype=int)
            candidates = candidates[~truth_matched[candidates]]
            if candidates.size == 0:
                continue
            cost = _candidate_cost(det[i], truth[candidates], config)
            best = int(np.argmin(cost))
            if np.isfinite(cost[best]):
                det_truth_index[i] = candidates[best]
                truth_matched[candidates[best]] = True
    return MatchResult(det_tp=det_truth_index >= 0, det_truth_index=det_truth_index, truth_matched=truth_matched)


def precision_recall_f1(result: MatchResult) -> Scores:
    """Precision, recall and F1 of a matching (0 where undefined)."""
    n_det, n_truth = result.det_tp.size, result.truth_matched.size
    n_tp = int(result.det_tp.sum())
    precision = n_tp / n_det if n_det else 0.0
    recall = float(result.truth_matched.sum()) / n_truth if n_truth else 0.0
    f1 = 2.0 * precision * recall / (precision + recall) if precision + recall > 0 else 0.0
    return Scores(n_det=n_det, n_truth=n_truth, n_tp=n_tp, precision=precision, recall=recall, f1=f1)


def scores_by_diameter(result: MatchResult, det_diameter: np.ndarray, truth_diameter: np.ndarray,
                       bin_edges: np.ndarray) -> pd.DataFrame:
    """Precision, recall and F1 per diameter bin ``[lo, hi)`` (same unit as the diameters).

    Recall is binned by the true diameter, precision by the detected diameter, so every
    detection and every true crater falls in exactly one bin. Columns: ``d_min, d_max,
    n_truth, n_det, n_tp, precision, recall, f1`` (NaN rates where a bin is empty).
    """
    edges = np.asarray(bin_edges, dtype=float)
    if edges.ndim != 1 or edges.size < 2 or np.any(np.diff(edges) <= 0):
        raise ValueError("bin_edges: expected at least two strictly increasing values")
    det_bin = np.digitize(np.asarray(det_diameter, float), edges) - 1
    truth_bin = np.digitize(np.asarray(truth_diameter, float), edges) - 1
    rows = []
    for b in range(edges.size - 1):
        in_det, in_truth = det_bin == b, truth_bin == b
        n_det, n_truth = int(in_det.sum()), int(in_truth.sum())
        n_tp = int(result.det_tp[in_det].sum())
        precision = n_tp / n_det if n_det else np.nan
        recall = float(result.truth_matched[in_truth].sum()) / n_truth if n_truth else np.nan
        f1 = 2 * precision * recall / (precision + recall) if n_det and n_truth and precision + recall > 0 else np.nan
        rows.append({"d_min": edges[b], "d_max": edges[b + 1], "n_truth": n_truth, "n_det": n_det, "n_tp": n_tp,
                     "precision": precision, "recall": recall, "f1": f1})
    return pd.DataFrame(rows)


def matched_errors(det: np.ndarray, truth: np.ndarray, result: MatchResult) -> pd.DataFrame:
    """Per-match errors: ``centre_offset_px``, ``centre_offset_rel`` (/ D_true), ``diameter_error_rel``
    ((D_det - D_true) / D_true), with ``det_index`` and ``truth_index``."""
    det = _as_circles(det, "det")
    truth = _as_circles(truth, "truth")
    det_index = np.flatnonzero(result.det_tp)
    truth_index = result.det_truth_index[det_index]
    d, t = det[det_index], truth[truth_index]
    offset = np.linalg.norm(d[:, :-1] - t[:, :-1], axis=1)
    return pd.DataFrame({"det_index": det_index, "truth_index": truth_index, "centre_offset_px": offset,
                         "centre_offset_rel": offset / t[:, -1],
                         "diameter_error_rel": (d[:, -1] - t[:, -1]) / t[:, -1]})
