"""Fusion of detections from several detectors: circle-IoU grouping, agreement confidence, provenance.

Each input table has at least ``image_col_px, image_row_px, image_diameter_px, confidence`` in one
pixel frame, plus any per-detector measurement columns. Detections of different detectors whose
circles overlap (IoU >= ``iou``) are one crater: its geometry comes from the member with the
smallest relative diameter sigma (``default_sigma_diameter`` where a detector gives none), its
confidence is the noisy-OR of the detectors' best confidences (independent agreement raises it),
and ``detector`` lists the agreeing detectors ("cnn+dem").
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from catalog.detect.circles import nms_groups

CIRCLE_COLUMNS = ["image_col_px", "image_row_px", "image_diameter_px"]
#: columns that belong to the circle and come from the detector that gives it
GEOMETRY_COLUMNS = CIRCLE_COLUMNS + ["sigma_xy_px", "sigma_diameter_px"]
#: order of the names in the ``detector`` label
LABEL_ORDER = ("cnn", "shadow", "dem")


@dataclass(frozen=True)
class FusionConfig:
    """Fusion parameters.

    iou: circle IoU above which detections are the same crater (0.3).
    default_sigma_diameter: relative diameter sigma of detections without one (the CNN), 0.08.
    solo_min_confidence: when a CNN table is given, craters found by one classical detector alone
        (no agreement) are kept only from this confidence (0.5; not tuned against CNN output yet).
    dem_solo_min_confidence: when an image detector ran too, craters found in the DEM alone are kept
        only from this confidence (0.5, tuned on sim seeds 1-3 with their NAC-DTM-like 1 m DTMs, whose
        correlated noise makes false pits).
    """

    iou: float = 0.3
    default_sigma_diameter: float = 0.08
    solo_min_confidence: float = 0.5
    dem_solo_min_confidence: float = 0.5


def fuse(tables: dict[str, pd.DataFrame], config: FusionConfig = FusionConfig()) -> pd.DataFrame:
    """Merge per-detector tables (keyed by detector name) into one table with a ``detector`` column.

    Non-geometry columns (e.g. ``shadow_length_px``) are taken from the first member that has a
    finite value, so measurements survive whichever detector gives the circle.
    """
    unknown = set(tables) - set(LABEL_ORDER)
    if unknown:
        raise ValueError(f"tables: unknown detector names {sorted(unknown)}; expected some of {LABEL_ORDER}")
    frames = [t.assign(detector=name) for name, t in tables.items() if len(t)]
    if not frames:
        columns = sorted({c for t in tables.values() for c in t.columns} | {"detector"})
        return pd.DataFrame(columns=columns)
    all_det = pd.concat(frames, ignore_index=True)
    names = all_det["detector"].to_numpy()
    confidence = np.clip(all_det["confidence"].to_numpy(float), 0.0, 1.0)
    groups = nms_groups(all_det[CIRCLE_COLUMNS].to_numpy(float), confidence, config.iou)
    diameter = all_det["image_diameter_px"].to_numpy(float)
    sigma = all_det.get("sigma_diameter_px", pd.Series(np.nan, index=all_det.index)).to_numpy(float) / diameter
    sigma = np.where(np.isfinite(sigma), sigma, config.default_sigma_diameter)
    # each group's geometry comes from its most precise member (first in the group on ties)
    groups = [g[np.argsort(sigma[g], kind="stable")] for g in groups]
    geometry = [c for c in GEOMETRY_COLUMNS if c in all_det.columns]
    extra = [c for c in all_det.columns if c not in geometry + ["confidence", "detector"]]
    first = np.array([g[0] for g in groups], dtype=int)
    out = all_det.iloc[first][geometry].reset_index(drop=True)
    label_index = {n: i for i, n in enumerate(LABEL_ORDER)}
    codes = np.array([label_index[n] for n in names])
    fused_conf = np.empty(len(groups))
    labels = []
    extra_values = {c: all_det[c].to_numpy(float) for c in extra}
    extra_out = {c: np.full(len(groups), np.nan) for c in extra}
    for gi, group in enumerate(groups):
        best = np.zeros(len(LABEL_ORDER))  # best confidence per detector (0 when absent)
        np.maximum.at(best, codes[group], confidence[group])
        present = np.zeros(len(LABEL_ORDER), bool)
        present[codes[group]] = True
        fused_conf[gi] = 1.0 - np.prod(1.0 - best)
        labels.append("+".join(LABEL_ORDER[i] for i in np.flatnonzero(present)))
        for c, values in extra_values.items():
            finite = values[group][np.isfinite(values[group])]
            if finite.size:
                extra_out[c][gi] = finite[0]
    out["confidence"] = fused_conf
    out["detector"] = labels
    for c in extra:
        out[c] = extra_out[c]
    ran = {name for name, t in tables.items() if len(t)}
    floor = np.zeros(len(out))
    if "cnn" in ran:
        floor[out["detector"].isin(["shadow", "dem"]).to_numpy()] = config.solo_min_confidence
    if ran & {"cnn", "shadow"}:
        dem_only = (out["detector"] == "dem").to_numpy()
        floor[dem_only] = np.maximum(floor[dem_only], config.dem_solo_min_confidence)
    return out[out["confidence"].to_numpy() >= floor].reset_index(drop=True)
