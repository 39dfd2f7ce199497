"""Image-based classical detector: the shadow/highlight pair that the sun direction produces.

Two complementary views of the same pair, chosen by the sun incidence:
- moderate incidence: linear shape-from-shading (``shading.pseudo_height``) turns each
  dark-then-bright pair into a bowl, which the DEM detector (scale space + rim fit) finds;
- high incidence: shadows dominate and break the linear model, so circles are fitted to the
  sun-facing edges of shadows (``shadow_arcs``), checked against the lit anti-sun wall.
The sun azimuth comes from the caller (metadata) or is estimated from the image.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from catalog.detect.circles import nms_groups
from catalog.detect.classical_dem import DemDetectorConfig, detect_dem_craters
from catalog.detect.scale_space import ScaleSpaceConfig
from catalog.detect.shading import (ShadingConfig, estimate_sun_azimuth, estimate_sun_incidence, pseudo_height,
                                    relative_radiance)
from catalog.detect.shadow_arcs import ARC_COLUMNS, ShadowArcConfig, detect_shadow_arcs

LOG = logging.getLogger(__name__)

#: both views report the shadow-arc columns (shape-from-shading rows have no shadow length: NaN)
IMAGE_COLUMNS = ARC_COLUMNS


@dataclass(frozen=True)
class ImageDetectorConfig:
    """Image detector parameters.

    shading / arcs: shape-from-shading and shadow-arc settings.
    relief: DEM detector run on the pseudo-height; its thresholds are in pseudo-height units, which
        underestimate shadowed bowls: depth/D 0.03 (tuned on sim seeds 1-3), scale-space response 0.003
        (NAC training tiles; neutral on sim).
    sfs_max_incidence_deg: shape-from-shading is used up to this incidence (80).
    arcs_min_incidence_deg: shadow arcs are used from this incidence (55).
    nms_iou: circle IoU merging the two views (0.4).
    arc_solo_min_confidence: where shape-from-shading ran, shadow arcs it does not confirm are kept only
        from this confidence (0.4, sim seeds 1-3: on rough sites they are mostly shadows of roughness); confirmed
        arcs still give their shadow length to the merged crater.
    """

    shading: ShadingConfig = field(default_factory=ShadingConfig)
    arcs: ShadowArcConfig = field(default_factory=ShadowArcConfig)
    relief: DemDetectorConfig = field(default_factory=lambda: DemDetectorConfig(
        min_depth_ratio=0.03, scale_space=ScaleSpaceConfig(min_response=0.003)))
    sfs_max_incidence_deg: float = 80.0
    arcs_min_incidence_deg: float = 55.0
    nms_iou: float = 0.4
    arc_solo_min_confidence: float = 0.4


@dataclass(frozen=True)
class ImageDetections:
    """Image detections (:data:`IMAGE_COLUMNS`, pixels) and the sun geometry actually used (degrees)."""

    craters: pd.DataFrame
    sun_azimuth_deg: float
    sun_incidence_deg: float


def detect_image_craters(image: np.ndarray, sun_azimuth_deg: float | None = None,
                         sun_incidence_deg: float | None = None,
                         config: ImageDetectorConfig = ImageDetectorConfig(), source: str = "image") -> ImageDetections:
    """Detect craters in a nadir orbital image (any numeric dtype, row 0 = north).

    Sun azimuth in degrees clockwise from north towards the sun, incidence in degrees from the
    zenith; each is estimated from the image when None.
    """
    rel = relative_radiance(image, source, background_px=config.shading.background_px)
    if sun_azimuth_deg is None:
        sun_azimuth_deg = estimate_sun_azimuth(image, config.shading)
        LOG.info("%s: estimated sun azimuth %.1f deg", source, sun_azimuth_deg)
    if sun_incidence_deg is None:
        sun_incidence_deg = estimate_sun_incidence(rel, config.shading)
        LOG.info("%s: estimated sun incidence %.1f deg", source, sun_incidence_deg)
    incidence = float(sun_incidence_deg)
    if not 0.0 < incidence < 90.0:
        raise ValueError(f"sun_incidence_deg: expected a value in (0, 90), got {incidence}")
    parts = []
    sfs_ran = incidence <= config.sfs_max_incidence_deg
    if sfs_ran:
        relief = pseudo_height(rel, sun_azimuth_deg, incidence, config.shading)
        found = detect_dem_craters(relief, config.relief, source=source)
        parts.append(found.assign(shadow_length_px=np.nan)[IMAGE_COLUMNS])
    if incidence >= config.arcs_min_incidence_deg:
        parts.append(detect_shadow_arcs(rel, sun_azimuth_deg, config.arcs)[IMAGE_COLUMNS])
    craters = pd.concat([p for p in parts if len(p)], ignore_index=True) if any(len(p) for p in parts) \
        else pd.DataFrame(columns=IMAGE_COLUMNS, dtype=float)
    if len(craters):
        groups = nms_groups(craters[["image_col_px", "image_row_px", "image_diameter_px"]].to_numpy(),
                            craters["confidence"].to_numpy(), config.nms_iou)
        lengths = craters["shadow_length_px"].to_numpy(float)
        confidence = craters["confidence"].to_numpy(float)
        is_arc = np.isfinite(lengths)
        # an arc alone (no shape-from-shading member) must be confident where shape-from-shading ran
        groups = [g for g in groups if not (sfs_ran and is_arc[g].all()
                                            and confidence[g].max() < config.arc_solo_min_confidence)]
        merged = craters.iloc[[g[0] for g in groups]].copy()
        # keep the shadow length measured by the arc view where either view found the crater
        merged["shadow_length_px"] = [np.nanmax(lengths[g]) if is_arc[g].any() else np.nan for g in groups]
        craters = merged.reset_index(drop=True)
    LOG.debug("%s: %d image craters", source, len(craters))
    return ImageDetections(craters=craters, sun_azimuth_deg=float(sun_azimuth_deg), sun_incidence_deg=incidence)
