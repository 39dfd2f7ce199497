"""From network output to circles: heatmap peaks, regression read-out, cross-level circle NMS."""
from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch.nn import functional as F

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


def circle_iou(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Area IoU of circles ``a`` (3,) and each of ``b`` (k, 3) given as ``col, row, diameter``."""
    r1, r2 = a[2] / 2.0, b[:, 2] / 2.0
    d = np.hypot(b[:, 0] - a[0], b[:, 1] - a[1])
    area1, area2 = np.pi * r1 ** 2, np.pi * r2 ** 2
    with np.errstate(divide="ignore", invalid="ignore"):
        c1 = np.clip((d ** 2 + r1 ** 2 - r2 ** 2) / (2.0 * d * r1), -1.0, 1.0)
        c2 = np.clip((d ** 2 + r2 ** 2 - r1 ** 2) / (2.0 * d * r2), -1.0, 1.0)
        lens = (r1 ** 2 * np.arccos(c1) + r2 ** 2 * np.arccos(c2)
                - 0.5 * np.sqrt(np.clip((-d + r1 + r2) * (d + r1 - r2) * (d - r1 + r2) * (d + r1 + r2), 0, None)))
    inter = np.where(d >= r1 + r2, 0.0, np.where(d <= np.abs(r1 - r2), np.minimum(area1, area2), lens))
    return inter / (area1 + area2 - inter)


def circle_nms(circles: np.ndarray, iou_threshold: float) -> np.ndarray:
    """Indices of ``circles`` (k, 4: col, row, diameter, score) kept by greedy circle-IoU NMS,
    highest score first (returned in that order)."""
    if len(circles) == 0:
        return np.zeros(0, dtype=int)
    order = np.argsort(-circles[:, 3], kind="stable")
    tree = cKDTree(circles[:, :2])
    max_radius = circles[:, 2].max() / 2.0
    suppressed = np.zeros(len(circles), dtype=bool)
    keep = []
    for i in order:
        if suppressed[i]:
            continue
        keep.append(i)
        near = np.asarray(tree.query_ball_point(circles[i, :2], circles[i, 2] / 2.0 + max_radius), dtype=int)
        near = near[~suppressed[near] & (near != i)]
        if near.size:
            suppressed[near[circle_iou(circles[i, :3], circles[near, :3]) > iou_threshold]] = True
    return np.asarray(keep, dtype=int)
