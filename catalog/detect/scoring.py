"""Scores of one detection table against one truth table under the project's matching rule.

"Don't care" handling (the default protocol, ``"dont_care"``): only true craters in ``truth_keep`` count for
recall, only detections in ``det_keep`` for precision; a kept detection matched to a true crater outside
``truth_keep`` (e.g. just under the size cut) is ignored, neither a hit nor a false alarm, and a true crater in
``truth_keep`` counts as found when any detection matches it, also one under the detection size cut.

Where the truth below the size cut is missing rather than known (the NAC labels stop at 8 px), the last clause
favours a detector that reports craters a little too small, so two stricter protocols are scored beside it
(``PROTOCOLS``): ``"size_cut_both"`` drops the detections outside ``det_keep`` and the truth outside ``truth_keep``
before matching (what counting craters above a size does), and ``"every_detection"`` keeps every detection and
drops only the truth outside ``truth_keep`` (a detection of an unlabelled small crater is a false alarm).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from catalog.detect.matching import (MatchConfig, MatchResult, match_detections, matched_errors, precision_recall_f1,
                                     scores_by_diameter)

#: diameter bins (pixels) of the by-size tables
DIAMETER_BINS_PX = (8.0, 12.0, 16.0, 24.0, 32.0, 48.0, 64.0, 128.0, 256.0, np.inf)


@dataclass(frozen=True)
class ScoredSet:
    """Matching outcome of one scene: kept-subset match result and the arrays it refers to."""

    result: MatchResult
    det: np.ndarray
    truth: np.ndarray
    det_depth: np.ndarray
    truth_depth: np.ndarray
    box_result: MatchResult | None


#: scoring protocols of ``score_scene`` (see the module docstring)
PROTOCOLS = ("dont_care", "size_cut_both", "every_detection")


def score_scene(det: np.ndarray, confidence: np.ndarray, truth: np.ndarray, truth_keep: np.ndarray,
                det_keep: np.ndarray, det_depth: np.ndarray | None = None,
                truth_depth: np.ndarray | None = None, protocol: str = "dont_care") -> ScoredSet:
    """Score detections (pixels) against the truth under ``protocol`` (``PROTOCOLS``): by default match all
    detections against all true craters, then restrict to the kept subsets. Raises ValueError for an unknown
    protocol."""
    det = np.asarray(det, float)
    truth = np.asarray(truth, float)
    nan_det, nan_truth = np.full(len(det), np.nan), np.full(len(truth), np.nan)
    det_depth = nan_det if det_depth is None else np.asarray(det_depth, float)
    truth_depth = nan_truth if truth_depth is None else np.asarray(truth_depth, float)
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol: expected one of {PROTOCOLS}, got {protocol!r}")
    if protocol != "dont_care":
        d = np.asarray(det_keep, bool) if protocol == "size_cut_both" else np.ones(len(det), bool)
        t = np.asarray(truth_keep, bool)
        return score_scene(det[d], np.asarray(confidence, float)[d], truth[t], np.ones(int(t.sum()), bool),
                           np.ones(int(d.sum()), bool), det_depth[d], truth_depth[t])
    full = match_detections(det, confidence, truth, MatchConfig(rule="circle"))
    result, d_sel = _restrict(full, truth_keep, det_keep)
    box = None
    if det.shape[-1] == 3:  # the box rule needs planar centres
        box, _ = _restrict(match_detections(det, confidence, truth, MatchConfig(rule="box")), truth_keep, det_keep)
    return ScoredSet(result=result, det=det[d_sel], truth=truth[truth_keep], det_depth=det_depth[d_sel],
                     truth_depth=truth_depth[truth_keep], box_result=box)


def _restrict(full: MatchResult, truth_keep: np.ndarray, det_keep: np.ndarray) -> tuple[MatchResult, np.ndarray]:
    """The match restricted to kept truth and kept, not-ignored detections, and that detection mask."""
    matched_kept = np.where(full.det_tp, truth_keep[np.maximum(full.det_truth_index, 0)], False)
    d_sel = det_keep & ~(full.det_tp & ~matched_kept)
    remap = np.full(truth_keep.size, -1)
    remap[truth_keep] = np.arange(int(truth_keep.sum()))
    index = np.where(full.det_tp, remap[np.maximum(full.det_truth_index, 0)], -1)[d_sel]
    return MatchResult(det_tp=index >= 0, det_truth_index=index, truth_matched=full.truth_matched[truth_keep]), d_sel


def _concat_results(scenes: list[ScoredSet], box: bool = False) -> tuple[MatchResult, np.ndarray, np.ndarray]:
    """One MatchResult over all scenes (truth indices offset per scene) and the stacked circles."""
    tps, idx, matched, dets, truths = [], [], [], [], []
    offset = 0
    for s in scenes:
        r = s.box_result if box else s.result
        tps.append(r.det_tp)
        idx.append(np.where(r.det_truth_index >= 0, r.det_truth_index + offset, -1))
        matched.append(r.truth_matched)
        dets.append(s.det)
        truths.append(s.truth)
        offset += len(s.truth)
    cat = lambda parts, shape: np.concatenate(parts) if parts else np.zeros(shape)  # noqa: E731
    width = scenes[0].det.shape[-1] if scenes else 3
    return (MatchResult(det_tp=cat(tps, 0).astype(bool), det_truth_index=cat(idx, 0).astype(int),
                        truth_matched=cat(matched, 0).astype(bool)), cat(dets, (0, width)), cat(truths, (0, width)))


def summarize(scenes: list[ScoredSet], bins: tuple[float, ...] = DIAMETER_BINS_PX) -> dict:
    """Overall P/R/F1 (circle and box rules), errors of matched craters, and a by-diameter table."""
    result, det, truth = _concat_results(scenes)
    overall = precision_recall_f1(result)
    has_box = all(s.box_result is not None for s in scenes)
    box_scores = precision_recall_f1(_concat_results(scenes, box=True)[0]) if has_box else None
    errors = matched_errors(det, truth, result)
    det_depth = np.concatenate([s.det_depth for s in scenes]) if scenes else np.zeros(0)
    truth_depth = np.concatenate([s.truth_depth for s in scenes]) if scenes else np.zeros(0)
    depth_rel = det_depth[errors["det_index"]] / truth_depth[errors["truth_index"]] - 1.0
    depth_rel = depth_rel[np.isfinite(depth_rel)]
    table = scores_by_diameter(result, det[:, -1], truth[:, -1], np.asarray(bins, float))
    table = table[(table["n_truth"] > 0) | (table["n_det"] > 0)]
    return {
        "n_scenes": len(scenes), "n_truth": overall.n_truth, "n_det": overall.n_det, "n_tp": overall.n_tp,
        "precision": overall.precision, "recall": overall.recall, "f1": overall.f1,
        "box_precision": box_scores.precision if box_scores else None,
        "box_recall": box_scores.recall if box_scores else None, "box_f1": box_scores.f1 if box_scores else None,
        "centre_error_rel_median": _median(errors["centre_offset_rel"]),
        "diameter_error_rel_median_abs": _median(np.abs(errors["diameter_error_rel"])),
        "diameter_error_rel_median": _median(errors["diameter_error_rel"]),
        "depth_error_rel_median_abs": _median(np.abs(depth_rel)), "depth_error_rel_median": _median(depth_rel),
        "n_depth": int(depth_rel.size),
        "by_diameter_px": _records(table),
    }


def _median(values: np.ndarray | pd.Series) -> float | None:
    values = np.asarray(values, float)
    return float(np.median(values)) if values.size else None


def _records(table: pd.DataFrame) -> list[dict]:
    return [{k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in row.items()}
            for row in table.to_dict(orient="records")]
