"""DEM-based crater detector: multi-scale depression candidates, then rim fitting on radial profiles.

Works on metre-scale DTMs (square pixels) and on global equirectangular DEMs, whose pixels are
narrower on the ground by cos(latitude): pass ``x_scale`` (pixel width / pixel height per row)
and the blurs and profiles become circular on the ground.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from catalog.detect.circles import nms_groups
from catalog.detect.rim import RimConfig, fit_rims
from catalog.detect.scale_space import ScaleSpaceConfig, depression_candidates, pyramid

LOG = logging.getLogger(__name__)

DETECTION_COLUMNS = ["image_col_px", "image_row_px", "image_diameter_px", "depth_px", "sigma_xy_px",
                     "sigma_diameter_px", "sigma_depth_px", "confidence"]


@dataclass(frozen=True)
class DemDetectorConfig:
    """DEM detector parameters.

    scale_space / rim: candidate search and rim fit (see their classes).
    min_depth_ratio: smallest accepted rim-to-floor depth / diameter of simple craters (0.04); with a
        known resolution, it and the scale-space threshold scale with :func:`fresh_depth_ratio`.
    nms_iou: circle IoU above which two detections are one crater (0.4).
    confidence_depth_ratio: depth / diameter at which the depth term of the confidence saturates (0.1;
        scaled like ``min_depth_ratio`` for complex craters).
    rim_offset_px: subtracted from every fitted rim radius, pixels (0.0). Bin-averaged DEMs smooth
        the rim cusp, whose steep inner and gentle outer slopes then peak outside the true crest.
    min_confidence: detections below this confidence are dropped (0.0).
    """

    scale_space: ScaleSpaceConfig = field(default_factory=ScaleSpaceConfig)
    rim: RimConfig = field(default_factory=RimConfig)
    min_depth_ratio: float = 0.04
    nms_iou: float = 0.4
    confidence_depth_ratio: float = 0.1
    rim_offset_px: float = 0.0
    min_confidence: float = 0.0


#: fresh simple lunar craters: depth / diameter (Pike 1980)
SIMPLE_DEPTH_RATIO = 0.2


def fresh_depth_ratio(diameter_m: np.ndarray | float) -> np.ndarray:
    """Depth / diameter of fresh lunar craters: 0.2 for simple craters, ``d = 1.044 D^0.301`` (km) for
    complex ones (Pike 1980), whichever is smaller."""
    d_km = np.maximum(np.asarray(diameter_m, float) / 1000.0, 1e-9)
    return np.minimum(SIMPLE_DEPTH_RATIO, 1.044 * d_km ** 0.301 / d_km)


def fill_nodata(height: np.ndarray, source: str) -> tuple[np.ndarray, np.ndarray]:
    """Float32 copy of ``height`` with NaN/inf replaced by the median, and the validity mask.

    Raises ``ValueError`` naming ``source`` when nothing is finite.
    """
    height = np.asarray(height, dtype=np.float32)
    if height.ndim != 2 or min(height.shape) < 3:
        raise ValueError(f"{source}: expected a 2-D raster of at least 3 x 3 pixels, got shape {height.shape}")
    valid = np.isfinite(height)
    if not valid.any():
        raise ValueError(f"{source}: no valid (finite) heights")
    return np.where(valid, height, np.median(height[valid])).astype(np.float32), valid


def detect_dem_craters(height_px: np.ndarray, config: DemDetectorConfig = DemDetectorConfig(),
                       x_scale: np.ndarray | None = None, source: str = "dem",
                       resolution_m: float | None = None) -> pd.DataFrame:
    """Detect craters on a height raster given in pixel units (height in metres / pixel height in metres).

    ``resolution_m`` (ground metres per pixel height), when known, lowers the depth thresholds of
    large craters in proportion to their fresh depth/diameter (complex craters are shallower).

    Returns a DataFrame with :data:`DETECTION_COLUMNS`: centre and diameter in raster pixels
    (diameter along a column, i.e. ground size / pixel height), depth and sigmas in pixel units,
    confidence in [0, 1].
    """
    filled, valid = fill_nodata(height_px, source)
    def relative_fresh_depth(diameter_px: np.ndarray | float) -> np.ndarray:
        if resolution_m is None:
            return np.ones_like(np.asarray(diameter_px, float))
        return fresh_depth_ratio(np.asarray(diameter_px, float) * resolution_m) / SIMPLE_DEPTH_RATIO

    candidates = depression_candidates(filled, config.scale_space, x_scale=x_scale, valid=valid,
                                       threshold_scale=lambda d: float(relative_fresh_depth(d)))
    LOG.debug("%s: %d scale-space candidates", source, len(candidates))
    if len(candidates) == 0:
        return pd.DataFrame(columns=DETECTION_COLUMNS, dtype=float)
    keep = [g[0] for g in nms_groups(candidates[:, :3], candidates[:, 3], config.nms_iou)]
    candidates = candidates[keep]
    levels = pyramid(filled, 12)
    fit = fit_rims(levels, candidates[:, :3], config.rim, x_scale=x_scale)
    with np.errstate(invalid="ignore", divide="ignore"):
        depth_ratio = fit.depth / fit.diameter_px
        fit_quality = np.exp(-fit.residual_px / (0.1 * fit.diameter_px))
    inside = (fit.row >= 0) & (fit.row <= filled.shape[0] - 1) & (fit.col >= 0) & (fit.col <= filled.shape[1] - 1)
    good = fit.ok & inside
    d_range = config.scale_space
    good &= (fit.diameter_px >= 0.8 * d_range.d_min_px) & (fit.diameter_px <= 1.2 * d_range.d_max_px)
    expected = relative_fresh_depth(fit.diameter_px)
    good &= depth_ratio >= config.min_depth_ratio * expected
    confidence = (fit.valid_fraction * fit_quality
                  * np.clip(depth_ratio / (config.confidence_depth_ratio * expected), 0.0, 1.0))
    out = pd.DataFrame({
        "image_col_px": fit.col, "image_row_px": fit.row,
        "image_diameter_px": fit.diameter_px - 2 * config.rim_offset_px,
        "depth_px": fit.depth, "sigma_xy_px": fit.sigma_centre_px, "sigma_diameter_px": fit.sigma_diameter_px,
        "sigma_depth_px": fit.sigma_depth, "confidence": confidence,
    })[good & (confidence >= config.min_confidence)].reset_index(drop=True)
    groups = nms_groups(out[["image_col_px", "image_row_px", "image_diameter_px"]].to_numpy(),
                        out["confidence"].to_numpy(), config.nms_iou)
    out = out.iloc[[g[0] for g in groups]].reset_index(drop=True)
    LOG.debug("%s: %d craters after rim fit", source, len(out))
    return out
