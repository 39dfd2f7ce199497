"""From network output to circles: heatmap peaks, regression read-out, cross-level circle NMS."""
from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch.nn import functional as F

from catalog.detect.circles import ball_pairs, circle_iou
from catalog.detect.cnn.preprocess import level_to_input_px


def decode_peaks(output: torch.Tensor, stride: int, min_score: float) -> np.ndarray:
    """Local maxima (3x3) of one output map ``(4, G, G)`` with heat >= ``min_score``.

    Returns ``(k, 4)`` float64 ``col_px, row_px, diameter_px, score`` in the pixel-index frame of the
    network input (one pyramid level); ``score`` is the raw heatmap probability.
    """
    logit = output[0]
    is_peak = logit == F.max_pool2d(logit[None, None], 3, stride=1, padding=1)[0, 0]
    is_peak &= logit >= float(np.log(min_score / (1.0 - min_score)))
    rows, cols = torch.nonzero(is_peak, as_tuple=True)
    reg = output[1:, rows, cols].double().numpy()
    score = torch.sigmoid(logit[rows, cols]).double().numpy()
    col = level_to_input_px(cols.double().numpy() + reg[1], stride)
    row = level_to_input_px(rows.double().numpy() + reg[2], stride)
    return np.column_stack([col, row, np.exp(reg[0]), score])


def circle_nms(circles: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Indices of ``circles`` (k, 4: col, row, diameter, score) kept by greedy circle-IoU NMS,
    highest score first (returned in that order); a circle is dropped when its IoU with a kept,
    higher-scoring one exceeds ``iou_threshold``.

    Vectorised: all overlapping pairs come from one k-d tree query (circles overlap only when their
    centres are closer than the larger diameter), their IoUs from one array call; the Python loop
    visits only the circles that overlap a lower-scoring one.
    """
    n = len(circles)
    if n == 0:
        return np.zeros(0, dtype=int)
    order = np.argsort(-circles[:, 3], kind="stable")
    rank = np.empty(n, dtype=int)
    rank[order] = np.arange(n)
    i, j = ball_pairs(cKDTree(circles[:, :2]), circles[:, :2], circles[:, 2], return_sorted=False)
    pair = (i != j) & (circles[i, 2] >= circles[j, 2])  # each pair from its larger circle (ties: twice)
    i, j = i[pair], j[pair]
    i, j = np.where(rank[i] < rank[j], i, j), np.where(rank[i] < rank[j], j, i)  # i outranks j
    over = circle_iou(circles[i, :3], circles[j, :3]) > iou_threshold
    i, j = i[over], j[over]
    by_rank = np.argsort(rank[i], kind="stable")
    i, j = i[by_rank], j[by_rank]
    bounds = np.flatnonzero(np.diff(i)) + 1
    suppressed = np.zeros(n, dtype=bool)
    for lead, victims in zip(i[np.r_[0, bounds]] if i.size else [], np.split(j, bounds)):
        if not suppressed[lead]:
            suppressed[victims] = True
    return order[~suppressed[order]]
