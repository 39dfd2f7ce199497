"""Merge orbital and high-resolution detections into one crater list (metres, site CRS).

1. Within each source, detections of the same crater (from neighbouring tiles) are fused.
2. Where the descent ortho covers the ground, high resolution wins: orbital craters up to
   ``highres_max_diameter_m`` lying wholly in the coverage are dropped, and larger ones are dropped
   when a high-resolution detection of the same crater exists.
3. What remains is concatenated (high-res first), and fused once more across sources.
Before fusing, each source's ``sigma_xy_m`` is calibrated (``catalog.db.position_sigma``: the detector
sigma plus the source role's model error, in quadrature), so the catalogue's centre sigmas are honest.
Fusing keeps, of each group of duplicates, the detection of the preferred source, then the highest
confidence (ties: the smallest position); no value is averaged, so each row stays one measurement.
"""
from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pandas as pd
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from catalog.db.position_sigma import PositionSigmaModel
from pipelines.stage_config import MergeConfig
from pipelines.stage_ortho import fully_covered


def duplicate_groups(x: np.ndarray, y: np.ndarray, d: np.ndarray, config: MergeConfig) -> np.ndarray:
    """Group label per crater: two craters share a group (transitively) when their centres are within
    ``fuse_distance_frac`` of the larger diameter and their diameters within ``fuse_diameter_ratio``."""
    n = len(x)
    if n == 0:
        return np.zeros(0, dtype=int)
    tree = cKDTree(np.column_stack([x, y]))
    pairs = tree.query_pairs(r=config.fuse_distance_frac * float(d.max()), output_type="ndarray")
    if len(pairs):
        i, j = pairs[:, 0], pairs[:, 1]
        dist = np.hypot(x[i] - x[j], y[i] - y[j])
        big, small = np.maximum(d[i], d[j]), np.minimum(d[i], d[j])
        keep = (dist <= config.fuse_distance_frac * big) & (big <= config.fuse_diameter_ratio * small)
        i, j = i[keep], j[keep]
    else:
        i = j = np.zeros(0, dtype=int)
    graph = coo_matrix((np.ones(len(i)), (i, j)), shape=(n, n))
    return connected_components(graph, directed=False)[1]


def fuse_duplicates(craters: pd.DataFrame, config: MergeConfig, rank: np.ndarray | None = None) -> pd.DataFrame:
    """One row per duplicate group: lowest ``rank`` (source preference, default 0) first, then highest
    confidence, then smallest (x, y). Sets ``n_fused``: detections represented (summed over an
    existing ``n_fused``)."""
    if craters.empty:
        return craters.assign(n_fused=pd.Series(dtype=int))
    groups = duplicate_groups(craters.x_m.to_numpy(float), craters.y_m.to_numpy(float),
                              craters.diameter_m.to_numpy(float), config)
    confidence = craters["confidence"].to_numpy(float) if "confidence" in craters else np.ones(len(craters))
    order = np.lexsort((craters.y_m.to_numpy(), craters.x_m.to_numpy(), -confidence,
                        np.zeros(len(craters)) if rank is None else rank, groups))
    first = order[np.r_[True, groups[order][1:] != groups[order][:-1]]]
    weights = craters["n_fused"].to_numpy(float) if "n_fused" in craters else None
    sizes = np.bincount(groups, weights=weights).astype(int)
    fused = craters.iloc[np.sort(first)].copy()
    fused["n_fused"] = sizes[groups[np.sort(first)]]
    return fused.reset_index(drop=True)


def merge_sources(orbital: pd.DataFrame, highres: pd.DataFrame,
                  is_covered: Callable[[np.ndarray, np.ndarray], np.ndarray], config: MergeConfig,
                  sigma_model: PositionSigmaModel | None = None) -> pd.DataFrame:
    """Merge per the module rules. ``is_covered(x_m, y_m)`` -> bool array, True where a point lies in
    the high-resolution coverage; an orbital crater counts as covered when its whole outline is (the
    rule the ortho detections pass too). ``sigma_model`` calibrates each source's ``sigma_xy_m`` (metres;
    None = its fitted defaults). Returns the merged craters with ``n_fused``."""
    sigma_model = sigma_model or PositionSigmaModel()
    orbital = fuse_duplicates(sigma_model.apply(orbital, "orbital"), config)
    highres = fuse_duplicates(sigma_model.apply(highres, "highres"), config)
    covered = fully_covered(is_covered, orbital.x_m, orbital.y_m, orbital.diameter_m)
    keep = ~(covered & (orbital.diameter_m.to_numpy() <= config.highres_max_diameter_m))
    combined = pd.concat([highres, orbital[keep]], ignore_index=True)
    rank = np.r_[np.zeros(len(highres)), np.ones(int(keep.sum()))]
    merged = fuse_duplicates(combined, config, rank=rank)
    return merged.sort_values(["y_m", "x_m"], kind="stable").reset_index(drop=True)
