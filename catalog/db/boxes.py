"""Map-frame boxes (xmin, ymin, xmax, ymax metres) traced as outlines, for reprojecting their edges."""
from __future__ import annotations

import numpy as np


def box_outline(bbox: tuple[float, float, float, float], per_side: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Closed counter-clockwise outline of ``bbox`` from the south-west corner, ``per_side`` vertices per side
    (so a transform of the points also follows the curved edges of the box in another CRS)."""
    xmin, ymin, xmax, ymax = bbox
    t = np.linspace(0.0, 1.0, per_side, endpoint=False)
    dx, dy = xmax - xmin, ymax - ymin
    xs = np.concatenate([xmin + t * dx, np.full_like(t, xmax), xmax - t * dx, np.full_like(t, xmin)])
    ys = np.concatenate([np.full_like(t, ymin), ymin + t * dy, np.full_like(t, ymax), ymax - t * dy])
    return np.append(xs, xs[0]), np.append(ys, ys[0])
