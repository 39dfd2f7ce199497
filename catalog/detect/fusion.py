"""Fusion of detections from several detectors: circle-IoU grouping, agreement confidence, provenance.

Each input table has at least ``image_col_px, image_row_px, image_diameter_px, confidence`` in one
pixel frame, plus any per-detector measurement columns. Every detector has already suppressed its own
duplicates, so fusion never merges two detections of one detector: the tables are taken in
:data:`LABEL_ORDER`, and each detection joins the existing crater it overlaps most (circle IoU >=
``iou``) or starts a new one. A crater's geometry comes from the member of the first detector in
``geometry_priority`` that found it (else from the member with the smallest relative diameter
sigma), its confidence is the noisy-OR of the detectors' best confidences
(independent agreement raises it), and ``detector`` lists the agreeing detectors ("cnn+dem").
Craters that one detector found alone must reach that detector's solo threshold.
"""
from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import pandas as pd
from scipy.spatial import cKDTree

from catalog.detect.circles import ball_pairs, circle_iou

CIRCLE_COLUMNS = ["image_col_px", "image_row_px", "image_diameter_px"]
#: columns that belong to the circle and come from the detector that gives it
GEOMETRY_COLUMNS = CIRCLE_COLUMNS + ["sigma_xy_px", "sigma_diameter_px"]
#: order of the names in the ``detector`` label
LABEL_ORDER = ("cnn", "shadow", "dem")
#: joins the names of the detectors that found a fused crater (e.g. "cnn+shadow")
LABEL_SEPARATOR = "+"


@dataclass(frozen=True)
class FusionConfig:
    """Fusion parameters (tuned on NAC training tiles and sim seeds 100-102; see docs/benchmarks/detect.md).

    iou: circle IoU above which detections of different detectors are the same crater (0.4).
    default_sigma_diameter: relative diameter sigma of detections without one (the CNN), 0.08.
    geometry_priority: detectors whose circle is taken first when they are in a group, in order;
        groups without any take the member with the smallest relative diameter sigma (("cnn",): on
        the tuning sets CNN circles matched better than the shadow detector's and than the rim fit
        on sim's 1 m NAC-like DTMs, F1 0.625 against 0.603).
    cnn_solo_min_confidence: CNN detections that no classical detector confirms are kept from this
        calibrated confidence (0.35, the CNN's own validated cut); confirmed ones are kept from the
        CNN candidate cut (``DetectConfig.cnn_candidate_confidence``).
    shadow_solo_min_confidence: when the CNN ran, image-classical detections it does not confirm are
        kept only from this confidence (inf = never: on the tuning sets they lowered F1 at every
        threshold tried, 0.4-0.8).
    dem_solo_min_confidence: when an image detector ran too, craters found in the DEM alone are kept
        only from this confidence (0.5, tuned on sim seeds 1-3 with their NAC-DTM-like 1 m DTMs, whose
        correlated noise makes false pits).
    """

    iou: float = 0.4
    default_sigma_diameter: float = 0.08
    geometry_priority: tuple[str, ...] = ("cnn",)
    cnn_solo_min_confidence: float = 0.35
    shadow_solo_min_confidence: float = math.inf
    dem_solo_min_confidence: float = 0.5

    def __post_init__(self) -> None:
        unknown = set(self.geometry_priority) - set(LABEL_ORDER)
        if unknown:
            raise ValueError(f"geometry_priority: unknown detectors {sorted(unknown)}; expected some of {LABEL_ORDER}")


def _assign_groups(circles: np.ndarray, codes: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Crater index of every detection: detector by detector (in ``codes`` order), each detection joins
    the crater with the largest circle IoU with its first member (the first such crater on ties), or starts a
    new crater. Vectorised per detector: one k-d tree query and one IoU call over all candidate pairs."""
    group = np.full(len(circles), -1)
    leaders = np.zeros(0, dtype=int)
    for code in np.unique(codes):
        members = np.flatnonzero(codes == code)
        if leaders.size:
            tree = cKDTree(circles[leaders, :2])
            reach = _join_reach(circles[members, 2], circles[leaders, 2].max(), iou_threshold)
            k, lead = ball_pairs(tree, circles[members, :2], reach)   # lead: positions in leaders
            m = members[k]
            iou = circle_iou(circles[m], circles[leaders[lead]])
            best = np.lexsort((lead, -iou, m))  # per member: largest IoU, then the earliest crater
            first = best[np.r_[True, m[best][1:] != m[best][:-1]]] if best.size else best
            join = first[iou[first] >= iou_threshold]
            group[m[join]] = group[leaders[lead[join]]]
        new = members[group[members] < 0]
        group[new] = np.arange(len(leaders), len(leaders) + len(new))
        leaders = np.concatenate([leaders, new])
    return group


def _join_reach(diameter: np.ndarray, max_leader_diameter: float, iou_threshold: float) -> np.ndarray:
    """Centre distance (pixels) beyond which no crater's first member has circle IoU >= ``iou_threshold`` with
    a detection of ``diameter``: overlapping circles are closer than the sum of their radii, and IoU >= t > 0
    needs the partner's radius below radius / sqrt(t) (its area is at most the intersection / t)."""
    reach = (diameter + max_leader_diameter) / 2.0
    if iou_threshold > 0.0:
        reach = np.minimum(reach, diameter / 2.0 * (1.0 + 1.0 / np.sqrt(iou_threshold)) + 1e-9)
    return reach


def _donor_first_order(crater: np.ndarray, codes: np.ndarray, sigma: np.ndarray, priority: tuple[str, ...]
                       ) -> np.ndarray:
    """Detections sorted by crater, each crater's geometry donor first: priority detector, then smallest
    relative diameter ``sigma``, then input order."""
    rank_of_code = np.array([priority.index(name) if name in priority else len(priority) for name in LABEL_ORDER])
    return np.lexsort((sigma, rank_of_code[codes], crater))


def _first_finite(values: np.ndarray, crater: np.ndarray, n_craters: int) -> np.ndarray:
    """Per crater, the first finite entry of ``values`` (sorted by ``crater``), NaN where none is finite."""
    out = np.full(n_craters, np.nan)
    finite = np.isfinite(values)
    seen, index = np.unique(crater[finite], return_index=True)
    out[seen] = values[finite][index]
    return out


def _solo_floor(labels: pd.Series, ran: set[str], config: FusionConfig) -> np.ndarray:
    """Minimum fused confidence per crater: the solo threshold of the one detector that found it."""
    floor = np.zeros(len(labels))
    if "cnn" in ran:
        floor[(labels == "cnn").to_numpy()] = config.cnn_solo_min_confidence
        floor[(labels == "shadow").to_numpy()] = config.shadow_solo_min_confidence
    if ran & {"cnn", "shadow"}:
        floor[(labels == "dem").to_numpy()] = config.dem_solo_min_confidence
    return floor


def fuse(tables: dict[str, pd.DataFrame], config: FusionConfig = FusionConfig()) -> pd.DataFrame:
    """Merge per-detector tables (keyed by detector name) into one table with a ``detector`` column (the
    agreeing detectors) and a ``geometry_source`` column (the detector whose circle was taken).

    Non-geometry columns (e.g. ``shadow_length_px``) are taken from the first member that has a
    finite value, so measurements survive whichever detector gives the circle.
    """
    unknown = set(tables) - set(LABEL_ORDER)
    if unknown:
        raise ValueError(f"tables: unknown detector names {sorted(unknown)}; expected some of {LABEL_ORDER}")
    frames = [t.assign(detector=name) for name, t in tables.items() if len(t)]
    if not frames:
        columns = sorted({c for t in tables.values() for c in t.columns} | {"detector", "geometry_source"})
        return pd.DataFrame(columns=columns)
    all_det = pd.concat(frames, ignore_index=True)
    label_index = {n: i for i, n in enumerate(LABEL_ORDER)}
    codes = np.array([label_index[n] for n in all_det["detector"]])
    confidence = np.clip(all_det["confidence"].to_numpy(float), 0.0, 1.0)
    crater = _assign_groups(all_det[CIRCLE_COLUMNS].to_numpy(float), codes, config.iou)
    n_craters = int(crater.max()) + 1
    diameter = all_det["image_diameter_px"].to_numpy(float)
    sigma = all_det.get("sigma_diameter_px", pd.Series(np.nan, index=all_det.index)).to_numpy(float) / diameter
    sigma = np.where(np.isfinite(sigma), sigma, config.default_sigma_diameter)
    order = _donor_first_order(crater, codes, sigma, config.geometry_priority)
    starts = np.searchsorted(crater[order], np.arange(n_craters))
    first = order[starts]
    geometry = [c for c in GEOMETRY_COLUMNS if c in all_det.columns]
    extra = [c for c in all_det.columns if c not in geometry + ["confidence", "detector"]]
    out = all_det.iloc[first][geometry].reset_index(drop=True)
    best = np.zeros((n_craters, len(LABEL_ORDER)))  # best confidence per crater and detector (0 when absent)
    np.maximum.at(best, (crater, codes), confidence)
    fused_conf = 1.0 - np.prod(1.0 - best, axis=1)
    present = np.zeros((n_craters, len(LABEL_ORDER)), dtype=bool)
    present[crater, codes] = True
    label_of = np.array([LABEL_SEPARATOR.join(n for n, on in zip(LABEL_ORDER, mask) if on)
                         for mask in itertools.product((False, True), repeat=len(LABEL_ORDER))], dtype=object)
    labels = label_of[present @ (1 << np.arange(len(LABEL_ORDER))[::-1])]
    extra_out = {c: _first_finite(all_det[c].to_numpy(float)[order], crater[order], n_craters) for c in extra}
    out["confidence"] = fused_conf
    out["detector"] = list(labels)
    out["geometry_source"] = [LABEL_ORDER[c] for c in codes[first]]
    for c in extra:
        out[c] = extra_out[c]
    ran = {name for name, t in tables.items() if len(t)}
    return out[out["confidence"].to_numpy() >= _solo_floor(out["detector"], ran, config)].reset_index(drop=True)
