"""3-DOF particle filter localizing a rover against a crater catalog.

Measurement model (see ``onboard.likelihood_field``): every detection is scored independently as a mixture of
"a catalog crater of compatible diameter is near its map position" and clutter. This is the likelihood field of
the whole detection set rather than the seed paper's mean IoU: it is a proper likelihood (so the weights and the
covariance mean something), a false detection or a crater missing from the catalog costs a bounded penalty instead
of vetoing a particle, catalog craters the rover misses cost nothing, and it is a table lookup per detection and
particle. When the prior is too wide for the particles to sample it densely, the filter localizes globally
(``onboard.global_loc``) and reports ``status="lost"`` until a fix is accepted.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np

from onboard.crater_map import CraterMap
from onboard.estimate import Estimate, check_finite, check_prior, position_std_m
from onboard.geometry import Pose, wrap_angle
from onboard.global_loc import GlobalConfig, GlobalFix, GlobalLocalizer
from onboard.likelihood_field import LikelihoodField, MeasurementConfig
from onboard.motion import MotionNoise
from onboard.search_handoff import GlobalSearchHandoff

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PFConfig:
    """Particle filter settings.

    heading_noise_per_m: odometry heading error per metre driven (rad/m), beside the ``odometry_noise`` argument.
    resample_neff: resample when the effective sample size falls below this fraction of the particles.
    roughening: post-resampling jitter as a fraction of the optimal Gaussian-kernel bandwidth (regularised PF).
    capture_m, capture_deg: a particle this close to the truth (m, deg) scores like the truth.
    min_capture_particles: expected particles inside the capture volume below which the filter searches globally.
    lost_std_m: the status is "lost" while the position standard deviation exceeds this (m).
    sigma_group_ratio: detections are scored in groups whose position sigmas (4th column) lie within this factor
        of each other, each group with its own likelihood table built for its median sigma, so near and far
        (stereo) detections each count with their own accuracy.
    max_fields: likelihood tables kept for reuse (one per sigma group in use).
    measurement, global_search: the detection model and the global-localization settings.
    """

    heading_noise_per_m: float = 0.0005
    resample_neff: float = 0.5
    roughening: float = 0.5
    capture_m: float = 1.5
    capture_deg: float = 2.0
    min_capture_particles: float = 20.0
    lost_std_m: float = 5.0
    sigma_group_ratio: float = 2.0
    max_fields: int = 4
    measurement: MeasurementConfig = field(default_factory=MeasurementConfig)
    global_search: GlobalConfig = field(default_factory=GlobalConfig)


def sigma_groups(sigma: np.ndarray, ratio: float) -> list[np.ndarray]:
    """Index groups of ``sigma`` (m; NaN = unknown, its own group) whose values lie within the factor ``ratio``
    of the group's smallest, smallest sigmas first."""
    order = np.argsort(sigma)               # NaN last
    values = sigma[order]
    n_known = int(np.count_nonzero(~np.isnan(values)))
    groups: list[np.ndarray] = []
    i = 0
    while i < n_known:
        j = max(int(np.searchsorted(values[:n_known], values[i] * ratio, side="left")), i + 1)
        groups.append(order[i:j])
        i = j
    if n_known < len(order):
        groups.append(order[n_known:])
    return groups


def systematic_indices(w: np.ndarray, u: float) -> np.ndarray:
    """Systematic resampling: the index of the particle under each of the positions (u + j) / n, j = 0..n-1, on
    the cumulative normalised weights ``w`` (u in [0, 1)), in ascending order; computed by counting the positions
    at or below each cumulative weight instead of one binary search per position."""
    cdf = np.cumsum(w)
    cdf[-1] = 1.0
    below = np.floor(cdf * len(w) - u) + 1.0
    return np.repeat(np.arange(len(w)), np.diff(below, prepend=0.0).astype(np.int64))


class ParticleFilter(GlobalSearchHandoff):
    """Particle filter over (x_m, y_m, heading_rad) in the map frame.

    ``prior``/``prior_sigma``: Gaussian prior (m, m, rad 1-sigma); ``odometry_noise``: 1-sigma odometry error as a
    fraction of the distance driven; ``seed`` seeds every random draw.
    """

    def __init__(self, cmap: CraterMap, prior: Pose, prior_sigma: tuple[float, float, float],
                 n_particles: int = 5000, odometry_noise: float = 0.02, seed: int = 0,
                 config: PFConfig | None = None) -> None:
        if n_particles < 10:
            raise ValueError(f"n_particles: need at least 10, got {n_particles}")
        check_finite("odometry_noise", odometry_noise)
        self.config = config or PFConfig()
        if not self.config.sigma_group_ratio > 1 or self.config.max_fields < 1:
            raise ValueError("PFConfig: sigma_group_ratio must be > 1 and max_fields >= 1")
        self.cmap = cmap
        self.n = int(n_particles)
        self.motion = MotionNoise(translation_rel=odometry_noise, heading_per_m=self.config.heading_noise_per_m,
                                  heading_rel=odometry_noise)
        self._rng = np.random.default_rng(seed)
        self._fields: list[LikelihoodField] = []   # most recently used first
        self._global: GlobalLocalizer | None = None
        self._n_matched = 0
        self.particles = np.zeros((self.n, 3))
        self.log_w = np.zeros(self.n)
        self._w: np.ndarray | None = None
        cov = check_prior(prior, prior_sigma)
        self._start(prior.as_array(), cov)

    # -- set-up -----------------------------------------------------------------------------------------------
    def _covered(self, cov: np.ndarray) -> bool:
        """Whether ``n`` particles sample the Gaussian ``cov`` densely enough to capture the true pose."""
        cfg = self.config
        vol = (2.0 * np.pi) ** 1.5 * np.sqrt(max(np.linalg.det(cov), 0.0))
        capture = np.pi * cfg.capture_m**2 * 2.0 * np.deg2rad(cfg.capture_deg)
        return self.n * min(capture / max(vol, 1e-30), 1.0) >= cfg.min_capture_particles

    def _start(self, mean: np.ndarray, cov: np.ndarray) -> None:
        """Sample particles from N(mean, cov), or fall back to the global search when they cannot cover it."""
        if not self._covered(cov):
            log.info("prior too wide for %d particles: global search", self.n)
            self._global = GlobalLocalizer(self.cmap, mean, cov, self.motion, self.config.measurement,
                                           self.config.global_search)
            return
        self._global = None
        self.particles = np.asfortranarray(mean + self._rng.standard_normal((self.n, 3)) @ np.linalg.cholesky(cov).T)
        self.particles[:, 2] = wrap_angle(self.particles[:, 2])
        self.log_w = np.zeros(self.n)
        self._w = None

    def set_map(self, cmap: CraterMap) -> None:
        """Swap the crater map (e.g. a new catalog window as the rover moves) keeping the particle set.

        A global search that is still running keeps the map it started with until it converges.
        """
        self.cmap = cmap
        self._fields = []

    # -- filter steps (predict/update/searching come from GlobalSearchHandoff) ----------------------------------
    def _propagate(self, dx: float, dy: float, dheading: float) -> None:
        """Sample the motion model for every particle (rover-frame increment)."""
        self.motion.sample(self.particles, dx, dy, dheading, self._rng)

    def _start_from_fix(self, fix: GlobalFix) -> None:
        """Resample the particles around an accepted global fix."""
        self._start(fix.start, fix.start_cov)

    def _update_local(self, det: np.ndarray, sightings: np.ndarray | None = None) -> None:
        """Weight the particles by checked detections (k, 4), one likelihood table per sigma group, each
        detection's log-likelihood raised to its exponent (``MeasurementConfig.sighting_exponents``)."""
        if not len(det):
            return
        log_l = np.zeros(self.n)
        scored: list[tuple[np.ndarray, float]] = []   # per group: log L (n, k_g) and the table's clutter level
        box = self.particles[:, :2].min(axis=0), self.particles[:, :2].max(axis=0)
        for group in sigma_groups(det[:, 3], self.config.sigma_group_ratio):
            found = self._field_for(det[group], *box)
            if found is None:  # the cloud spread beyond what the particles can sample: search globally again
                self._start(*self._moments(self._weights()))
                self._update(det, sightings)
                return
            fld, (var_det, var_cat) = found
            alpha = self.config.measurement.sighting_exponents(var_det, var_cat,
                                                               None if sightings is None else sightings[group])
            ll = fld.log_likelihood(self.particles[:, 0], self.particles[:, 1], self.particles[:, 2], det[group])
            if np.ndim(alpha) == 0:   # no sightings given: one exponent, the sum first (as before they existed)
                log_l += alpha * (ll @ np.ones(ll.shape[1], dtype=np.float32))
            else:
                log_l += ll @ alpha.astype(np.float32)
            scored.append((ll, fld.log_clutter))
        self.log_w += log_l
        self.log_w -= self.log_w.max()
        self._w = None
        best = int(np.argmax(self.log_w))
        self._n_matched = sum(int(np.count_nonzero(ll[best] > clutter + 1.0)) for ll, clutter in scored)
        if self._neff() < self.config.resample_neff * self.n:
            self._resample()

    def _field_for(self, det: np.ndarray, p_lo: np.ndarray, p_hi: np.ndarray
                   ) -> tuple[LikelihoodField, tuple[float, float]] | None:
        """The lookup table for detections of one sigma group and the detection / catalog position variances
        (m^2) its likelihood exponents derive from; a table is reused while it covers the particles' sensing reach
        (particle box ``p_lo``-``p_hi``, m, map frame) at a kernel sigma within 15 %, else rebuilt.

        None when, at a rebuild, the particle cloud has grown too wide for the particles to cover it.
        """
        meas = self.config.measurement
        sig_det = np.nanmedian(det[:, 3]) if np.isfinite(det[:, 3]).any() else meas.position_sigma_m
        reach = float(np.hypot(det[:, 0], det[:, 1]).max())
        lo, hi = p_lo - reach, p_hi + reach
        variances = self._error_model(sig_det, lo, hi)
        sigma = float(np.sqrt(sum(variances)))
        for i, fld in enumerate(self._fields):
            if fld.contains(lo[0], lo[1], hi[0], hi[1]) and abs(fld.sigma_m / sigma - 1.0) <= 0.15:
                self._fields.insert(0, self._fields.pop(i))
                return fld, variances
        if not self._covered(self._moments(self._weights())[1]):
            return None
        half = max(meas.half_size_m, 0.5 * float((hi - lo).max()) + 20.0)
        center = (float(0.5 * (lo[0] + hi[0])), float(0.5 * (lo[1] + hi[1])))
        self._fields = [LikelihoodField(self.cmap, center, half, sigma, meas)] + \
            self._fields[: self.config.max_fields - 1]
        return self._fields[0], variances

    def _error_model(self, sig_det: float, lo: np.ndarray, hi: np.ndarray) -> tuple[float, float]:
        """Detection and catalog position variances (m^2) for the box lo-hi: the kernel sigma of the table is
        their combined sigma, and they set the likelihood exponents."""
        idx = self.cmap.query_bbox(lo[0], lo[1], hi[0], hi[1])
        var_cat = float(np.median(self.cmap.sigma[idx])) ** 2 if len(idx) else 0.0
        return float(sig_det) ** 2, var_cat

    def _weights(self) -> np.ndarray:
        """Normalised particle weights (cached until the log-weights change)."""
        if self._w is None:
            w = np.exp(self.log_w - self.log_w.max())
            self._w = w / w.sum()
        return self._w

    def _neff(self) -> float:
        w = self._weights()
        return float(1.0 / np.dot(w, w))

    def _resample(self) -> None:
        """Systematic resampling, then a small Gaussian jitter shaped like the particle covariance."""
        w = self._weights()
        _, cov = self._moments(w)
        idx = systematic_indices(w, self._rng.random())
        h = self.config.roughening * (4.0 / (self.n * 5.0)) ** (1.0 / 7.0)
        chol = np.linalg.cholesky(cov + np.diag([1e-8, 1e-8, 1e-10]))
        jitter = (h * chol) @ self._rng.standard_normal((3, self.n))
        resampled = np.empty_like(self.particles, order="F")
        for i in range(3):
            np.take(self.particles[:, i], idx, out=resampled[:, i])
            resampled[:, i] += jitter[i]
        resampled[:, 2] = wrap_angle(resampled[:, 2])
        self.particles = resampled
        self.log_w = np.zeros(self.n)
        self._w = None

    def _moments(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Weighted mean (circular in heading) and covariance of the particles."""
        p = self.particles
        h32 = p[:, 2].astype(np.float32)
        h = float(np.arctan2(np.dot(w, np.sin(h32)), np.dot(w, np.cos(h32))))
        mean = np.array([np.dot(w, p[:, 0]), np.dot(w, p[:, 1]), h])
        d = p - mean
        d[:, 2] = wrap_angle(d[:, 2])
        cov = (d * w[:, None]).T @ d / max(1.0 - np.dot(w, w), 1e-12)
        return mean, cov

    def estimate(self) -> Estimate:
        """Weighted-mean pose, covariance (m^2, m^2, rad^2) and status ("lost" during global search or wide spread)."""
        if self._global is not None:
            mean, cov = self._global.estimate()
            return Estimate(Pose.from_array(mean), cov, "lost", 0, float("nan"))
        w = self._weights()
        mean, cov = self._moments(w)
        lost = position_std_m(cov) > self.config.lost_std_m
        return Estimate(Pose.from_array(mean), cov, "lost" if lost else "tracking", self._n_matched,
                        float(1.0 / np.dot(w, w)))
