"""Shadow/highlight craters at high sun incidence: circles fitted to the sun-side edges of shadows.

When the sun is low, a crater's sun-side inner wall is in shadow and the shadow starts at the rim
crest, so the edge of each shadow that faces the sun is an arc of the rim. A circle fitted to that
arc gives centre and diameter; the shadow length along the sun direction gives the depth later
(``measure.shadow_depth``). A crater is accepted when the fitted centre lies on the anti-sun
side of the arc (a hill's shadow edge bends the other way) and the anti-sun wall is bright.

Pixel frame: row 0 = north; sun direction from :func:`shading.sun_direction_px`.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import pandas as pd

from catalog.detect.shading import sun_direction_px

ARC_COLUMNS = ["image_col_px", "image_row_px", "image_diameter_px", "shadow_length_px", "sigma_xy_px",
               "sigma_diameter_px", "confidence"]


@dataclass(frozen=True)
class ShadowArcConfig:
    """Shadow-arc detector parameters.

    shadow_level: relative radiance (image / median - 1) below which a pixel is shadow (-0.6).
    highlight_level: relative radiance above which the anti-sun wall counts as lit (0.1).
    smooth_px: Gaussian pre-smoothing, pixels (0.7).
    min_area_px: smallest shadow kept, pixels (4).
    d_min_px / d_max_px: accepted diameters, pixels (6 / 400).
    min_arc_points: sun-facing edge pixels needed for a fit (4).
    diameter_gain: rim diameter / fitted arc diameter (1.38); the shadow edge runs inside the rim crest
        and is shorter than the full rim chord, calibrated on tuning renders (eval_terrain seeds 0-9).
    centre_shift: centre displacement away from the sun, fraction of the diameter (0.06), likewise.
    shadow_length_gain: true / thresholded shadow length (1.11): the mask misses the penumbral ends;
        likewise calibrated.
    min_sigma_diameter: relative diameter sigma floor (0.08), the scatter of the calibrated gain.
    """

    shadow_level: float = -0.6
    highlight_level: float = 0.1
    smooth_px: float = 0.7
    min_area_px: int = 4
    d_min_px: float = 6.0
    d_max_px: float = 400.0
    min_arc_points: int = 4
    diameter_gain: float = 1.38
    centre_shift: float = 0.06
    shadow_length_gain: float = 1.11
    min_sigma_diameter: float = 0.08


def _arc_fits(labels: np.ndarray, edge: np.ndarray, n_labels: int) -> tuple[np.ndarray, ...]:
    """Kasa circle fit of the edge pixels of every label, via per-label sums: cx, cy, r, rms, n."""
    rows, cols = np.nonzero(edge)
    lab = labels[rows, cols]
    x, y = cols.astype(float), rows.astype(float)
    count = np.bincount(lab, minlength=n_labels).astype(float)
    safe = np.maximum(count, 1.0)
    mx, my = np.bincount(lab, x, n_labels) / safe, np.bincount(lab, y, n_labels) / safe
    u, v = x - mx[lab], y - my[lab]  # centred for conditioning
    s = lambda w: np.bincount(lab, w, n_labels)  # noqa: E731
    suu, svv, suv = s(u * u), s(v * v), s(u * v)
    rhs_u, rhs_v = s(u * (u * u + v * v)) / 2.0, s(v * (u * u + v * v)) / 2.0
    det = suu * svv - suv ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        uc = (rhs_u * svv - rhs_v * suv) / det
        vc = (rhs_v * suu - rhs_u * suv) / det
        r = np.sqrt(uc ** 2 + vc ** 2 + (suu + svv) / safe)
        resid = np.hypot(u - uc[lab], v - vc[lab]) - r[lab]
        rms = np.sqrt(np.bincount(lab, resid ** 2, n_labels) / safe)
    return mx + uc, my + vc, r, rms, count


def _sample(image: np.ndarray, cols: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Bilinear samples of ``image`` at float (k, m) positions; NaN outside."""
    return cv2.remap(image, cols.astype(np.float32), rows.astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)


def detect_shadow_arcs(rel: np.ndarray, sun_azimuth_deg: float,
                       config: ShadowArcConfig = ShadowArcConfig()) -> pd.DataFrame:
    """Craters from shadow arcs in relative radiance ``rel`` (image / median - 1, float32).

    Returns :data:`ARC_COLUMNS` in image pixels; ``shadow_length_px`` is the shadow's extent
    along the sun direction through the fitted centre.
    """
    smooth = cv2.GaussianBlur(rel, (0, 0), config.smooth_px) if config.smooth_px > 0 else rel
    shadow = (smooth < config.shadow_level).astype(np.uint8)
    n_labels, labels, stats, _ = cv2.connectedComponentsWithStats(shadow, connectivity=8)
    s = sun_direction_px(sun_azimuth_deg)
    # edge pixels: shadow whose neighbour one pixel towards the sun is lit
    shift = np.float32([[1, 0, -s[0]], [0, 1, -s[1]]])
    towards_sun = cv2.warpAffine(shadow, shift, shadow.shape[::-1], flags=cv2.INTER_NEAREST,
                                 borderMode=cv2.BORDER_REPLICATE)
    edge = (shadow == 1) & (towards_sun == 0)
    cx, cy, r, rms, n_edge = _arc_fits(labels, edge, n_labels)
    area = stats[:, cv2.CC_STAT_AREA]
    ok = (np.arange(n_labels) > 0) & (area >= config.min_area_px) & (n_edge >= config.min_arc_points)
    rim_diameter = 2.0 * r * config.diameter_gain
    ok &= np.isfinite(r) & (rim_diameter >= config.d_min_px) & (rim_diameter <= config.d_max_px)
    # the rim arc bends around a centre on the anti-sun side of the arc's mean point
    mx = np.bincount(labels[edge], np.nonzero(edge)[1].astype(float), n_labels) / np.maximum(n_edge, 1)
    my = np.bincount(labels[edge], np.nonzero(edge)[0].astype(float), n_labels) / np.maximum(n_edge, 1)
    with np.errstate(invalid="ignore"):
        behind = ((cx - mx) * s[0] + (cy - my) * s[1]) / r  # -1 for a half-circle arc
    ok &= behind < -0.2
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return pd.DataFrame(columns=ARC_COLUMNS, dtype=float)
    cx, cy, r, rms, n_edge = cx[idx], cy[idx], r[idx], rms[idx], n_edge[idx]
    arc = np.clip(-behind[idx], 0.0, 1.0)
    # the rim circle: the arc circle enlarged and moved away from the sun (calibrated, see config)
    radius = r * config.diameter_gain
    col = cx - 2.0 * config.centre_shift * radius * s[0]
    row = cy - 2.0 * config.centre_shift * radius * s[1]
    # shadow length: shadow pixels on the diameter along the sun direction, sun-side rim to far rim
    t = np.linspace(-1.0, 1.0, 41)
    along = _sample(shadow.astype(np.float32), col[:, None] + np.outer(radius, t) * s[0],
                    row[:, None] + np.outer(radius, t) * s[1])
    shadow_length = np.nansum(along > 0.5, axis=1) * (2.0 * radius / (t.size - 1)) * config.shadow_length_gain
    # highlight: the upper anti-sun wall (0.6 - 1.0 R from the centre, away from the sun) is lit
    far = np.linspace(0.6, 1.0, 5)
    lit = _sample(smooth, col[:, None] - np.outer(radius, far) * s[0], row[:, None] - np.outer(radius, far) * s[1])
    lit_fraction = np.nanmean(lit > config.highlight_level, axis=1)
    full_shadow = shadow_length >= 1.6 * radius  # a crater full of shadow hides its far wall
    pair = np.where(full_shadow, 0.5, lit_fraction)
    confidence = pair * arc * np.exp(-rms / (0.1 * r + 0.5))
    keep = (pair > 0) & (shadow_length > 0)
    sigma_fit = np.hypot(rms, 0.3) * config.diameter_gain
    out = pd.DataFrame({
        "image_col_px": col, "image_row_px": row, "image_diameter_px": 2.0 * radius,
        "shadow_length_px": shadow_length, "sigma_xy_px": sigma_fit * np.sqrt(2.0 / n_edge),
        "sigma_diameter_px": np.maximum(2.0 * sigma_fit / np.sqrt(n_edge) / np.maximum(arc, 0.2),
                                        config.min_sigma_diameter * 2.0 * radius), "confidence": confidence,
    })
    return out[keep].reset_index(drop=True)
