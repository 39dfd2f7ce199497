"""Lidar front end: crater detection in one levelled rover-frame lidar scan."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from onboard.detect.cloud import CloudDetectorConfig, prepare_cloud, validate_points
from onboard.detect.depression import DepressionConfig
from onboard.detect.prior_guided import CatalogPrior, FieldOfView, detect_in_cloud
from onboard.detect.rim_fit import RimFitConfig
from onboard.detect.types import CraterDetections


@dataclass(frozen=True)
class LidarDetectorConfig:
    """Lidar detector parameters: per-point height noise ``noise_m`` (m, 1 sigma; dominated by the terrain
    roughness that no crater model explains, not by the ~2 cm range noise), the height of the lidar origin above
    the rover-frame origin ``sensor_height_m`` (m; HDL-32E on a 1.8 m mast, the simulator's default mount) and the
    shared detector settings, with lidar values (tuning seeds 0-5 of ``make bench-onboard``) for: 16 candidates
    ranked by contrast x sqrt(radius) (``DepressionConfig``; the rings' small pits crowded 5 m craters out of 12
    ranked by contrast alone), and the rim radius calibration 1.07 (median diameter bias there -2.7 % at 1.04)."""

    noise_m: float = 0.05
    sensor_height_m: float = 1.8
    cloud: CloudDetectorConfig = field(default_factory=lambda: CloudDetectorConfig(
        depression=DepressionConfig(max_candidates=16, rank_radius_power=0.5),
        rim=RimFitConfig(radius_scale=1.07)))


def detect_lidar(points: np.ndarray, config: LidarDetectorConfig = LidarDetectorConfig(),
                 prior: CatalogPrior | None = None) -> CraterDetections:
    """Craters in a lidar scan ``points`` (N, 3: x forward, y left, z up; metres, levelled rover frame).

    With a ``prior`` (catalog + pose estimate) the predicted catalog craters are fitted first (prior-guided mode)
    and reported with their ``catalog_id``; the blind search adds the others.

    Non-finite returns are ignored; an empty scan, or one without enough ground returns, gives no detections.
    Raises ValueError when ``points`` is not (N, 3).
    """
    pts = validate_points(points)
    cloud = prepare_cloud(pts, np.full(len(pts), config.noise_m), config.cloud, (0.0, 0.0, config.sensor_height_m))
    return detect_in_cloud(cloud, config.cloud, FieldOfView(max_range_m=config.cloud.max_range_m), prior)
