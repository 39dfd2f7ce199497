"""Circle geometry shared by the detectors and fusion: circle IoU and IoU-based grouping (NMS).

Circles are ``(n, 3)`` arrays of ``col, row, diameter`` in one pixel frame.
"""
from __future__ import annotations

import itertools

import numpy as np
from scipy.spatial import cKDTree


def circle_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Intersection over union of circle areas, element-wise over broadcast ``(..., 3)`` arrays."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    r1, r2 = a[..., 2] / 2.0, b[..., 2] / 2.0
    d = np.hypot(a[..., 0] - b[..., 0], a[..., 1] - b[..., 1])
    small, large = np.minimum(r1, r2), np.maximum(r1, r2)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos1 = np.clip((d ** 2 + r1 ** 2 - r2 ** 2) / (2.0 * d * r1), -1.0, 1.0)
        cos2 = np.clip((d ** 2 + r2 ** 2 - r1 ** 2) / (2.0 * d * r2), -1.0, 1.0)
        lens = (r1 ** 2 * np.arccos(cos1) + r2 ** 2 * np.arccos(cos2)
                - 0.5 * np.sqrt(np.clip((-d + r1 + r2) * (d + r1 - r2) * (d - r1 + r2) * (d + r1 + r2), 0.0, None)))
    inter = np.where(d >= r1 + r2, 0.0, np.where(d <= large - small, np.pi * small ** 2, lens))
    return inter / (np.pi * (r1 ** 2 + r2 ** 2) - inter)


def ball_pairs(tree: cKDTree, points: np.ndarray, radii: np.ndarray | float, return_sorted: bool | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """Every (query, tree point) index pair with the tree point within ``radii`` of query ``points`` (k, 2), as
    two flat arrays ordered by query (one ``query_ball_point`` call; ``return_sorted`` as there)."""
    near = tree.query_ball_point(points, radii, return_sorted=return_sorted)
    i = np.repeat(np.arange(len(points)), [len(x) for x in near])
    return i, np.fromiter(itertools.chain.from_iterable(near), dtype=int, count=len(i))


def overlapping_pairs(circles: np.ndarray, iou_threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """All ordered pairs ``(i, j)``, ``i != j``, of ``circles`` (n, 3) with circle IoU >= ``iou_threshold``
    (computed as ``circle_iou(circles[i], circles[j])``), sorted by ``i`` then ``j``.

    One k-d tree query and one vectorised IoU: IoU >= t needs a radius ratio >= sqrt(t) and a centre distance
    below the larger radius, so each partner lies within ``radius / sqrt(t)`` of the other's centre."""
    reach = circles[:, 2] / 2.0 / np.sqrt(iou_threshold)
    i, j = ball_pairs(cKDTree(circles[:, :2]), circles[:, :2], reach + 1e-9)
    i, j = i[i != j], j[i != j]
    keep = circle_iou(circles[i], circles[j]) >= iou_threshold
    return i[keep], j[keep]


def nms_groups(circles: np.ndarray, scores: np.ndarray, iou_threshold: float) -> list[np.ndarray]:
    """Greedy non-maximum suppression by circle IoU, highest score first.

    Returns one index array per kept circle: the kept index first, then the indices it suppressed
    (IoU >= ``iou_threshold`` with it and not already taken, in increasing index order), so callers can
    merge provenance. The overlaps come from :func:`overlapping_pairs`; the Python loop only does the
    greedy bookkeeping.
    """
    circles = np.asarray(circles, float).reshape(-1, 3)
    if not 0.0 < iou_threshold <= 1.0:
        raise ValueError(f"iou_threshold: expected a value in (0, 1], got {iou_threshold}")
    n = circles.shape[0]
    if n == 0:
        return []
    i, j = overlapping_pairs(circles, iou_threshold)
    start = np.searchsorted(i, np.arange(n + 1))
    taken = np.zeros(n, dtype=bool)
    groups = []
    for k in np.argsort(-np.asarray(scores, float), kind="stable"):
        if taken[k]:
            continue
        near = j[start[k]:start[k + 1]]
        members = near[~taken[near]]
        taken[k] = True
        taken[members] = True
        groups.append(np.concatenate([[k], members]).astype(int))
    return groups
