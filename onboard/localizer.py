"""One onboard localization cycle: odometry + a lidar scan or stereo pair -> craters -> pose estimate.

``Localizer`` owns the catalog window (the GeoParquet tiles around the current estimate, held in a
``onboard.tiles.TileCache`` and swapped as the rover nears the window edge), the crater detector (prior-guided by
the loaded catalog and the predicted pose) and one estimator (particle filter or parametric matcher). Between
detector and estimator it

- gates the detections: one that no catalog crater of compatible diameter can explain within the predicted pose
  uncertainty (``GateConfig``) is dropped, so false alarms and craters missing from the catalog cannot pull a
  tracking estimator onto a wrong crater;
- feeds the particle filter one group of detections of similar position sigma at a time (the filter scores a set
  of detections with one kernel width, so far stereo detections would otherwise count as much as near ones);
- re-starts the estimator from a wide prior (a global constellation search) when the gate has rejected every
  detection of several consecutive scans: the estimate then no longer explains what the rover sees
  (``RecoveryConfig``);
- watches whether the estimate keeps explaining the detections (a CUSUM test, ``IntegrityConfig``) and widens
  the belief around it when it does not: an estimator can be confidently wrong while the gate still passes
  detections, because the prior-guided fits are started where the wrong belief predicts craters.

For a narrow sensor (the stereo mast) ``look_pan`` says where to point it for the next frame: the pan whose
view holds the most catalog craters at the predicted pose (``onboard.pointing``).
"""
from __future__ import annotations

import dataclasses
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
from onboard.estimate import Estimate, check_finite, position_std_m
from onboard.geometry import Pose, rover_to_map
from onboard.parametric import ParametricConfig, ParametricLocalizer
from onboard.particle_filter import ParticleFilter, PFConfig
from onboard.pointing import MastPointer, PointingConfig
from onboard.tiles import TileCache, TileCatalog

log = logging.getLogger(__name__)

Sensor = Literal["lidar", "stereo"]
EstimatorName = Literal["pf", "parametric"]


@dataclass(frozen=True)
class GateConfig:
    """Association gate between detections and the loaded catalog, applied while the estimator tracks.

    A detection at rover range r (m) passes when a catalog crater lies within
    n_sigma * sqrt(s_pos^2 + s_det^2 + s_cat^2 + (r * s_heading)^2) + floor_m of its predicted map position
    (s_pos: largest position 1-sigma of the prediction, s_det: the detection's sigma, default_sigma_m when
    unknown; s_cat: the catalog crater's sigma; s_heading: heading 1-sigma in rad) and the detected and catalog
    diameters differ by less than the factor diameter_ratio.
    """

    enabled: bool = True
    n_sigma: float = 3.0
    floor_m: float = 1.0
    diameter_ratio: float = 1.6
    default_sigma_m: float = 0.5


@dataclass(frozen=True)
class RecoveryConfig:
    """Re-start of an estimator whose tracking has silently failed.

    When the gate rejects every detection of ``max_rejected_scans`` consecutive scans that each had at least
    ``min_detections`` detections, the estimator is re-created around its current estimate with the 1-sigma
    prior ``reinit_sigma_m`` / ``reinit_sigma_deg`` (wider than the estimators' local limits, so they run the
    global constellation search and report "lost" until it accepts a fix).
    """

    enabled: bool = True
    min_detections: int = 2
    max_rejected_scans: int = 3
    reinit_sigma_m: float = 25.0
    reinit_sigma_deg: float = 15.0


@dataclass(frozen=True)
class IntegrityConfig:
    """Integrity monitor: a CUSUM test (Page 1954) of "the estimate is wrong" against "it is right".

    After each update every detection that passed the gate counts as explained (the estimator matched it to a
    catalog crater, ``Estimate.n_matched``) or not (left to clutter). Gated-out detections do not count: most are
    craters the catalog lacks (about half of the detectable ones on the demo site), and a scan of nothing but
    gated-out detections is the lost-track recovery's case. A correct estimate explains a used detection with
    probability ``p_explained_ok``, a wrong one with ``p_explained_wrong`` (chance matches, and prior-guided fits
    placed by the wrong belief). The log-likelihood ratio of the two is summed over detections and floored at
    0; above ``threshold_nats`` the estimator is re-started around its own estimate with every 1-sigma at least
    ``inflate_sigma_m`` / ``inflate_sigma_deg`` (a local re-acquisition: the gate and the prior-guided search open
    up around the estimate, the estimators' multi-start and pair starts apply), and the sum restarts from 0.
    Defaults from the tuning drives (``pipelines.bench.onboard_traverses --seed-offset 10000``): 87-99 % of all
    detections were explained per drive while tracking correctly, 44 % after a parametric matcher had diverged;
    of the used ones 93.5-100 % per drive (36 lidar runs, tuning and fresh seeds).
    With 0.9 / 0.45 an unexplained used detection adds 1.7 nats and an explained one removes 0.7, so three
    unexplained and none explained in one scan, or a run of scans explaining under ~70 %, trigger it. On the 9
    lidar tuning drives x 2 estimators it fired once (parametric, RSIM-like seed 13203: heading 3-sigma 12.3 ->
    6.2 deg, median 0.65 -> 0.49 m); the other 17 runs were identical without it. Counting gated-out detections
    too made it fire twice on the demo drive while the PF was 0.2 m from the truth (3-sigma 0.99 -> 2.04 m).
    """

    enabled: bool = True
    p_explained_ok: float = 0.9
    p_explained_wrong: float = 0.45
    threshold_nats: float = 5.0
    inflate_sigma_m: float = 5.0
    inflate_sigma_deg: float = 10.0

    def evidence(self, n_explained: int, n_unexplained: int) -> float:
        """Log-likelihood ratio (nats) of a wrong against a correct estimate for one scan's detections."""
        return (n_explained * float(np.log(self.p_explained_wrong / self.p_explained_ok))
                + n_unexplained * float(np.log((1.0 - self.p_explained_wrong) / (1.0 - self.p_explained_ok))))


@dataclass(frozen=True)
class LocalizerConfig:
    """Settings of the onboard cycle.

    estimator: "pf" (particle filter) or "parametric" (Gaussian-mixture matcher).
    window_half_m: half-size of the square catalog window loaded around the estimate (m).
    reload_margin_m: the window is reloaded when the estimate comes this close to its edge (m).
    prior_guided: fit the predicted catalog craters before the blind search.
    guide_max_sigma_m: prior guidance is used only while the position 1-sigma is below this (m).
    min_confidence: detections below this confidence are not passed to the estimator.
    odometry_noise: 1-sigma odometry translation error as a fraction of the distance driven.
    heading_noise_deg_per_m: 1-sigma odometry heading error per metre driven (deg/m); the rover's odometry spec,
        0.2 deg/m as the simulator's wheel odometry (``sim.traverse.TraverseConfig``).
    n_particles, seed: particle filter settings (see ``onboard.ParticleFilter``).
    pf, parametric: the estimators' own settings; their ``heading_noise_per_m`` is replaced by
        ``heading_noise_deg_per_m`` so that both use the one odometry model above. The parametric crater
        Gaussians are 0.15 x radius wide, not the paper's radius / 2: that is 2-4 m for 5-15 m craters, several
        times the measured detection + catalog error (~0.6 m), so matches barely moved a 2 m prior and blind
        detections of craters missing from the catalog pulled it off (0.15 chosen on drive seeds 11-13).
    gate, recovery, integrity: detection gating, lost-track recovery and the integrity monitor (see their
        classes).
    lidar, stereo: detector settings.
    pointing: where ``Localizer.look_pan`` may turn the stereo mast and which craters it looks for.
    """

    estimator: EstimatorName = "pf"
    window_half_m: float = 300.0
    reload_margin_m: float = 80.0
    prior_guided: bool = True
    guide_max_sigma_m: float = 3.0
    min_confidence: float = 0.0
    odometry_noise: float = 0.02
    heading_noise_deg_per_m: float = 0.2
    n_particles: int = 3000
    seed: int = 0
    pf: PFConfig = field(default_factory=PFConfig)
    parametric: ParametricConfig = field(default_factory=lambda: ParametricConfig(shape_scale=0.15))
    gate: GateConfig = field(default_factory=GateConfig)
    recovery: RecoveryConfig = field(default_factory=RecoveryConfig)
    integrity: IntegrityConfig = field(default_factory=IntegrityConfig)
    lidar: LidarDetectorConfig = field(default_factory=LidarDetectorConfig)
    stereo: StereoDetectorConfig = field(default_factory=StereoDetectorConfig)
    pointing: PointingConfig = field(default_factory=PointingConfig)

    def __post_init__(self) -> None:
        if self.estimator not in ("pf", "parametric"):
            raise ValueError(f"estimator: expected 'pf' or 'parametric', got {self.estimator!r}")
        if not 0 < self.reload_margin_m < self.window_half_m:
            raise ValueError("reload_margin_m: must be in (0, window_half_m)")
        if not (self.odometry_noise >= 0 and self.heading_noise_deg_per_m >= 0):
            raise ValueError("odometry_noise, heading_noise_deg_per_m: must be >= 0")


@dataclass(frozen=True)
class CycleResult:
    """Output of one cycle: the pose estimate, the detections found (rover frame) and which of them passed the
    gate into the estimator (``used``, bool per detection), the cycle cost (ms of CPU time of this process for
    detection + estimator update: the cost on one core, unaffected by other load on the machine), whether the
    catalog window was reloaded, whether the estimator was re-started (lost-track recovery) and whether the
    integrity monitor widened the belief in this cycle."""

    estimate: Estimate
    detections: CraterDetections
    used: np.ndarray
    cycle_ms: float
    window_reloaded: bool
    recovered: bool = False
    widened: bool = False


def gate_detections(dets: CraterDetections, predicted: Estimate, cmap: CraterMap, gate: GateConfig) -> np.ndarray:
    """Bool mask of the detections (rover frame) that a catalog crater of ``cmap`` can explain from the predicted
    pose and its covariance (see ``GateConfig``); all False when the map is empty."""
    keep = np.zeros(len(dets), dtype=bool)
    if not len(dets) or not len(cmap):
        return keep
    rover_xy = np.column_stack([dets.x_forward_m, dets.y_left_m])
    map_xy = rover_to_map(predicted.pose, rover_xy)
    s_det = np.where(np.isfinite(dets.sigma_m), dets.sigma_m, gate.default_sigma_m)
    s_head = float(np.sqrt(max(predicted.cov[2, 2], 0.0)))
    spread2 = predicted.position_std_m**2 + s_det**2 + (np.hypot(rover_xy[:, 0], rover_xy[:, 1]) * s_head) ** 2
    s_cat_max = float(cmap.sigma.max())
    for i, (p, d) in enumerate(zip(map_xy, dets.diameter_m)):
        idx = cmap.query_radius(p[0], p[1], gate.n_sigma * np.sqrt(spread2[i] + s_cat_max**2) + gate.floor_m)
        if not len(idx):
            continue
        radius = gate.n_sigma * np.sqrt(spread2[i] + cmap.sigma[idx] ** 2) + gate.floor_m
        close = np.hypot(cmap.x[idx] - p[0], cmap.y[idx] - p[1]) <= radius
        ratio = np.maximum(cmap.diameter[idx] / d, d / cmap.diameter[idx])
        keep[i] = bool(np.any(close & (ratio < gate.diameter_ratio)))
    return keep


class Localizer:
    """Crater-based localizer for one rover: ``step(odometry, scan=... | stereo=...)`` once per sensor frame.

    ``catalog_dir`` is a tiled catalog (``build/NAME/catalog``); ``prior`` and ``prior_sigma`` (m, m, rad) the
    initial pose belief in the map frame. Raises FileNotFoundError when the catalog manifest is missing.
    """

    def __init__(self, catalog_dir: str | os.PathLike, prior: Pose, prior_sigma: tuple[float, float, float],
                 config: LocalizerConfig = LocalizerConfig()) -> None:
        self.catalog_dir = os.fspath(catalog_dir)
        self.config = config
        self.tiles = TileCache(TileCatalog(self.catalog_dir))
        self.window: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
        self.cmap = self._load_window(prior.x, prior.y)
        self.estimator = self._make_estimator(prior, prior_sigma)
        self._rejected_scans = 0
        self._cusum = 0.0       # integrity evidence (nats) that the estimate is wrong
        self.sightings: dict[int, int] = {}   # catalog id -> detections of it fused so far
        self.pointer = MastPointer(config.pointing)

    # -- catalog window -----------------------------------------------------------------------------------------
    def _load_window(self, x: float, y: float) -> CraterMap:
        h = self.config.window_half_m
        self.window = (x - h, y - h, x + h, y + h)
        cols = self.tiles.window(self.window)
        cmap = CraterMap(x=cols["x"], y=cols["y"], diameter=cols["diameter"], depth=cols["depth"],
                         sigma=cols["sigma"], ids=cols["ids"])
        log.info("catalog window around (%.0f, %.0f): %d craters from tiles %s", x, y, len(cmap),
                 ",".join(self.tiles.tile_ids))
        return cmap

    def _needs_reload(self, pose: Pose) -> bool:
        xmin, ymin, xmax, ymax = self.window
        m = self.config.reload_margin_m
        return not (xmin + m <= pose.x <= xmax - m and ymin + m <= pose.y <= ymax - m)

    def _make_estimator(self, prior: Pose, prior_sigma: tuple[float, float, float]
                        ) -> ParticleFilter | ParametricLocalizer:
        cfg = self.config
        heading_per_m = float(np.radians(cfg.heading_noise_deg_per_m))
        if cfg.estimator == "pf":
            return ParticleFilter(self.cmap, prior=prior, prior_sigma=prior_sigma, n_particles=cfg.n_particles,
                                  odometry_noise=cfg.odometry_noise, seed=cfg.seed,
                                  config=dataclasses.replace(cfg.pf, heading_noise_per_m=heading_per_m))
        return ParametricLocalizer(self.cmap, prior=prior, prior_sigma=prior_sigma, odometry_noise=cfg.odometry_noise,
                                   config=dataclasses.replace(cfg.parametric, heading_noise_per_m=heading_per_m))

    def _reload(self, est: Estimate) -> None:
        """Load the window around ``est`` and hand it to the estimator."""
        self.cmap = self._load_window(est.pose.x, est.pose.y)
        self.estimator.set_map(self.cmap)

    def _restart_wide(self, est: Estimate) -> None:
        """Lost-track recovery: a new estimator around ``est`` with the wide recovery prior (global search)."""
        rec = self.config.recovery
        log.warning("tracking lost near (%.1f, %.1f): %d scans unexplained, restarting with a %.0f m prior",
                    est.pose.x, est.pose.y, self._rejected_scans, rec.reinit_sigma_m)
        self.estimator = self._make_estimator(est.pose, (rec.reinit_sigma_m, rec.reinit_sigma_m,
                                                         float(np.radians(rec.reinit_sigma_deg))))
        self._rejected_scans = 0
        self._cusum = 0.0

    def _check_integrity(self, used: np.ndarray) -> bool:
        """Add this scan's evidence to the integrity CUSUM (``IntegrityConfig``); when it crosses the threshold,
        re-start the estimator around its estimate with the inflated sigmas. Returns whether it did."""
        cfg = self.config.integrity
        est = self.estimator.estimate()
        n_used = int(np.count_nonzero(used))
        if not cfg.enabled or not n_used or est.status != "tracking":
            return False
        explained = min(est.n_matched, n_used)
        self._cusum = max(0.0, self._cusum + cfg.evidence(explained, n_used - explained))
        if self._cusum <= cfg.threshold_nats:
            return False
        sigma = np.sqrt(np.diag(est.cov))
        widened = (max(sigma[0], cfg.inflate_sigma_m), max(sigma[1], cfg.inflate_sigma_m),
                   max(sigma[2], float(np.radians(cfg.inflate_sigma_deg))))
        log.warning("integrity: the estimate near (%.1f, %.1f) no longer explains the detections (%.1f nats); "
                    "widening it to %.0f m / %.0f deg", est.pose.x, est.pose.y, self._cusum, widened[0],
                    np.degrees(widened[2]))
        self.estimator = self._make_estimator(est.pose, widened)
        self._cusum = 0.0
        self._rejected_scans = 0
        return True

    # -- one cycle ------------------------------------------------------------------------------------------------
    def estimate(self) -> Estimate:
        """The current pose estimate."""
        return self.estimator.estimate()

    def look_pan(self, odometry: tuple[float, float, float]) -> float:
        """Mast pan (deg, CCW from the rover's +x) for the frame that ``odometry`` (dx forward m, dy left m,
        dheading rad since the last cycle) leads to: the pan of ``config.pointing`` whose view is expected to
        yield the most detections of loaded catalog craters from the predicted pose, given the estimate's
        uncertainty propagated through the estimator's own odometry model (``MotionNoise.propagate``;
        ``onboard.pointing.MastPointer``); 0 (ahead) when none is in reach. Call it before taking the frame, then
        ``step`` with the same odometry and that frame."""
        dx, dy, dh = (float(v) for v in odometry)
        check_finite("odometry", dx, dy, dh)
        est = self.estimator.estimate()
        mean, cov = self.estimator.motion.propagate(est.pose.as_array(), est.cov, dx, dy, dh)
        return self.pointer.choose(self.cmap, Pose.from_array(mean), position_std_m(cov),
                                   float(np.sqrt(max(cov[2, 2], 0.0))))

    def _detect(self, predicted: Estimate, scan: np.ndarray | None,
                stereo: tuple[np.ndarray, np.ndarray, Mapping[str, Any]] | None) -> CraterDetections:
        """Crater detections of this frame, prior-guided while the prediction is tight enough."""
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
        return dets.select(dets.confidence >= self.config.min_confidence)

    def _sighting_counts(self, dets: CraterDetections) -> np.ndarray:
        """Per detection, which sighting of its catalog crater it is (1 = first; ``sightings`` so far + 1), 0 for
        detections not matched to a catalog crater."""
        return np.array([self.sightings.get(int(i), 0) + 1 if i >= 0 else 0 for i in dets.catalog_id], dtype=np.int64)

    def _update_estimator(self, dets: CraterDetections, sightings: np.ndarray) -> None:
        """Update the estimator with ``dets`` and their ``sightings`` counts, and count them as sighted."""
        self.estimator.update(dets.as_array(), sightings)
        for i in dets.catalog_id[dets.catalog_id >= 0]:
            self.sightings[int(i)] = self.sightings.get(int(i), 0) + 1

    def _fuse(self, dets: CraterDetections, predicted: Estimate) -> tuple[np.ndarray, bool]:
        """Gate ``dets`` against the catalog, update the estimator (each detection weighted by which sighting of
        its catalog crater it is, ``MeasurementConfig.sighting_exponents``); returns (used mask, recovered by the
        lost-track recovery)."""
        cfg = self.config
        tracking = predicted.status == "tracking"
        used = (gate_detections(dets, predicted, self.cmap, cfg.gate) if cfg.gate.enabled and tracking
                else np.ones(len(dets), dtype=bool))
        if cfg.recovery.enabled and tracking and len(dets) >= cfg.recovery.min_detections:
            self._rejected_scans = 0 if used.any() else self._rejected_scans + 1
            if self._rejected_scans >= cfg.recovery.max_rejected_scans:
                self._restart_wide(predicted)
                self._update_estimator(dets, self._sighting_counts(dets))
                return np.ones(len(dets), dtype=bool), True
        self._update_estimator(dets.select(used), self._sighting_counts(dets)[used])
        return used, False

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
        dets = self._detect(predicted, scan, stereo)
        used, recovered = self._fuse(dets, predicted)
        widened = not recovered and self._check_integrity(used)
        return CycleResult(estimate=self.estimator.estimate(), detections=dets, used=used,
                           cycle_ms=1e3 * (time.process_time() - t0), window_reloaded=reloaded, recovered=recovered,
                           widened=widened)
