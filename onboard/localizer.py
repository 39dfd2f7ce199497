"""One onboard localization cycle: odometry + a lidar scan or stereo pair -> craters -> pose estimate.

``Localizer`` owns the catalog window (read from the GeoParquet tiles around the current estimate and reloaded
as the rover nears its edge), the crater detector (prior-guided by the loaded catalog and the predicted pose)
and one estimator (particle filter or parametric matcher).
"""
from __future__ import annotations

import logging
import os
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from onboard.crater_map import CraterMap
from onboard.detect.lidar import LidarDetectorConfig, detect_lidar
from onboard.detect.prior_guided import CatalogPrior
from onboard.detect.stereo import StereoDetectorConfig, detect_stereo
from onboard.detect.types import CraterDetections
from onboard.estimate import Estimate, check_finite
from onboard.geometry import Pose
from onboard.parametric import ParametricLocalizer
from onboard.particle_filter import ParticleFilter

log = logging.getLogger(__name__)

Sensor = Literal["lidar", "stereo"]
EstimatorName = Literal["pf", "parametric"]


@dataclass(frozen=True)
class LocalizerConfig:
    """Settings of the onboard cycle.

    estimator: "pf" (particle filter) or "parametric" (Gaussian-mixture matcher).
    window_half_m: half-size of the square catalog window loaded around the estimate (m).
    reload_margin_m: the window is reloaded when the estimate comes this close to its edge (m).
    prior_guided: fit the predicted catalog craters before the blind search.
    guide_max_sigma_m: prior guidance is used only while the position 1-sigma is below this (m).
    min_confidence: detections below this confidence are not passed to the estimator.
    n_particles, odometry_noise, seed: estimator settings (see ``onboard.ParticleFilter``).
    lidar, stereo: detector settings.
    """

    estimator: EstimatorName = "pf"
    window_half_m: float = 300.0
    reload_margin_m: float = 80.0
    prior_guided: bool = True
    guide_max_sigma_m: float = 3.0
    min_confidence: float = 0.0
    n_particles: int = 3000
    odometry_noise: float = 0.02
    seed: int = 0
    lidar: LidarDetectorConfig = field(default_factory=LidarDetectorConfig)
    stereo: StereoDetectorConfig = field(default_factory=StereoDetectorConfig)

    def __post_init__(self) -> None:
        if self.estimator not in ("pf", "parametric"):
            raise ValueError(f"estimator: expected 'pf' or 'parametric', got {self.estimator!r}")
        if not 0 < self.reload_margin_m < self.window_half_m:
            raise ValueError("reload_margin_m: must be in (0, window_half_m)")


@dataclass(frozen=True)
class CycleResult:
    """Output of one cycle: the pose estimate, the detections used (rover frame), the cycle cost (ms of CPU time of
    this process for detection + estimator update: the cost on one core, unaffected by other load on the machine)
    and whether the catalog window was reloaded in this cycle."""

    estimate: Estimate
    detections: CraterDetections
    cycle_ms: float
    window_reloaded: bool


class Localizer:
    """Crater-based localizer for one rover: ``step(odometry, scan=... | stereo=...)`` once per sensor frame.

    ``catalog_dir`` is a tiled catalog (``build/NAME/catalog``); ``prior`` and ``prior_sigma`` (m, m, rad) the
    initial pose belief in the map frame. Raises FileNotFoundError when the catalog manifest is missing.
    """

    def __init__(self, catalog_dir: str | os.PathLike, prior: Pose, prior_sigma: tuple[float, float, float],
                 config: LocalizerConfig = LocalizerConfig()) -> None:
        manifest = os.path.join(os.fspath(catalog_dir), "manifest.json")
        if not os.path.isfile(manifest):
            raise FileNotFoundError(f"{manifest}: catalog manifest not found")
        self.catalog_dir = os.fspath(catalog_dir)
        self.config = config
        self.window: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self.cmap = self._load_window(prior.x, prior.y)
        self.estimator = self._make_estimator(prior, prior_sigma)

    # -- catalog window -----------------------------------------------------------------------------------------
    def _load_window(self, x: float, y: float) -> CraterMap:
        h = self.config.window_half_m
        self.window = (x - h, y - h, x + h, y + h)
        cmap = CraterMap.from_parquet(self.catalog_dir, self.window)
        log.info("catalog window around (%.0f, %.0f): %d craters", x, y, len(cmap))
        return cmap

    def _needs_reload(self, pose: Pose) -> bool:
        xmin, ymin, xmax, ymax = self.window
        m = self.config.reload_margin_m
        return not (xmin + m <= pose.x <= xmax - m and ymin + m <= pose.y <= ymax - m)

    def _make_estimator(self, prior: Pose, prior_sigma: tuple[float, float, float]
                        ) -> ParticleFilter | ParametricLocalizer:
        cfg = self.config
        if cfg.estimator == "pf":
            return ParticleFilter(self.cmap, prior=prior, prior_sigma=prior_sigma, n_particles=cfg.n_particles,
                                  odometry_noise=cfg.odometry_noise, seed=cfg.seed)
        return ParametricLocalizer(self.cmap, prior=prior, prior_sigma=prior_sigma, odometry_noise=cfg.odometry_noise)

    def _reload(self, est: Estimate) -> None:
        """Load the window around ``est`` and hand it to the estimator (re-seeded from ``est`` when the estimator
        cannot swap its map)."""
        self.cmap = self._load_window(est.pose.x, est.pose.y)
        if hasattr(self.estimator, "set_map"):
            self.estimator.set_map(self.cmap)
            return
        sig = np.sqrt(np.maximum(np.diag(est.cov), [1e-4, 1e-4, 1e-6]))
        self.estimator = self._make_estimator(est.pose, (float(sig[0]), float(sig[1]), float(sig[2])))

    # -- one cycle ------------------------------------------------------------------------------------------------
    def estimate(self) -> Estimate:
        """The current pose estimate."""
        return self.estimator.estimate()

    def step(self, odometry: tuple[float, float, float], scan: np.ndarray | None = None,
             stereo: tuple[np.ndarray, np.ndarray, Mapping[str, Any]] | None = None) -> CycleResult:
        """Run one cycle.

        ``odometry`` = (dx forward m, dy left m, dheading rad) since the previous cycle; ``scan`` a lidar point
        cloud (N, 3, rover frame) or ``stereo`` = (left, right, calib) a rectified pair; neither = odometry only.
        Raises ValueError on non-finite odometry or when both sensors are given.
        """
        if scan is not None and stereo is not None:
            raise ValueError("step: give either scan or stereo, not both")
        dx, dy, dh = (float(v) for v in odometry)
        check_finite("odometry", dx, dy, dh)
        t0 = time.process_time()
        self.estimator.predict(dx, dy, dh)
        predicted = self.estimator.estimate()
        reloaded = self._needs_reload(predicted.pose)
        if reloaded:
            self._reload(predicted)
        prior = None
        if self.config.prior_guided and predicted.status == "tracking" \
                and predicted.position_std_m <= self.config.guide_max_sigma_m and len(self.cmap):
            prior = CatalogPrior(self.cmap, predicted.pose, predicted.position_std_m)
        if scan is not None:
            dets = detect_lidar(scan, self.config.lidar, prior)
        elif stereo is not None:
            dets = detect_stereo(stereo[0], stereo[1], stereo[2], self.config.stereo, prior)
        else:
            dets = CraterDetections()
        dets = dets.select(dets.confidence >= self.config.min_confidence)
        self.estimator.update(dets.as_array())
        est = self.estimator.estimate()
        return CycleResult(estimate=est, detections=dets, cycle_ms=1e3 * (time.process_time() - t0),
                           window_reloaded=reloaded)
