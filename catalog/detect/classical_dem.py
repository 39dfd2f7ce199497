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
    min_depth_ratio: smallest accepted rim-to-floor depth / diameter (0.04).
    nms_iou: circle IoU above which two detections are one crater (0.4).
    confidence_depth_ratio: depth / diameter at which the depth term of the confidence saturates (0.1).
    """

    scale_space: ScaleSpaceConfig = field(default_factory=ScaleSpaceConfig)
    rim: RimConfig = field(default_factory=RimConfig)
    min_depth_ratio: float = 0.04
    nms_iou: float = 0.4
    confidence_depth_ratio: float = 0.1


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
                       x_scale: np.ndarray | None = None, source: str = "dem") -> pd.DataFrame:
    """Detect craters on a height raster given in pixel units (height in metres / pixel height in metres).

    Returns a DataFrame with :data:`DETECTION_COLUMNS`: centre and diameter in raster pixels
    (diameter along a column, i.e. ground size / pixel height), depth and sigmas in pixel units,
    confidence in [0, 1].
    """
    filled, valid = fill_nodata(height_px, source)
    candidates = depression_candidates(filled, config.scale_space, x_scale=x_scale, valid=valid)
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
    good = fit.ok & inside & (depth_ratio >= config.min_depth_ratio)
    good &= (fit.diameter_px >= 0.8 * config.scale_space.d_min_px) & (fit.diameter_px <= 1.2 * config.scale_space.d_max_px)
    confidence = fit.valid_fraction * np.clip(depth_ratio / config.confidence_depth_ratio, 0.0, 1.0) * fit_quality
    out = pd.DataFrame({
        "image_col_px": fit.col, "image_row_px": fit.row, "image_diameter_px": fit.diameter_px,
        "depth_px": fit.depth, "sigma_xy_px": fit.sigma_centre_px, "sigma_diameter_px": fit.sigma_diameter_px,
        "sigma_depth_px": fit.sigma_depth, "confidence": confidence,
    })[good].reset_index(drop=True)
    groups = nms_groups(out[["image_col_px", "image_row_px", "image_diameter_px"]].to_numpy(),
                        out["confidence"].to_numpy(), config.nms_iou)
    out = out.iloc[[g[0] for g in groups]].reset_index(drop=True)
    LOG.debug("%s: %d craters after rim fit", source, len(out))
    return out
