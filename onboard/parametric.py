"""Parametric (Gaussian-mixture) crater matcher fused with odometry.

Every crater is a 2-D Gaussian with mean at its centre and sigma = ``shape_scale`` x radius (the seed paper's
radius / 2), widened by the detection and catalog position errors. With the detections mapped through a pose
theta, the pose-dependent part of the product approximation of KL(detections || catalog) (Hershey & Olsen 2007)
is the negative log-overlap  sum_a -log(clutter + sum_b w_ab N(R z_a + t; c_b, S_ab)), where w_ab scores the
diameter agreement. Adding the Gaussian odometry prior gives a MAP problem solved by a trust-region Newton method
(scipy) with analytic gradient and Hessian; the inverse Hessian at the optimum is the fused covariance, which
odometry then propagates to the next step (an iterated-EKF-like recursion). Wide priors go through the same
global constellation search as the particle filter.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

from onboard.crater_map import CraterMap
from onboard.estimate import Estimate, check_finite, check_prior
from onboard.geometry import Pose, wrap_angle
from onboard.global_loc import GlobalConfig, GlobalFix, GlobalLocalizer
from onboard.likelihood_field import MeasurementConfig
from onboard.motion import MotionNoise
from onboard.search_handoff import GlobalSearchHandoff


@dataclass(frozen=True)
class ParametricConfig:
    """Gaussian-mixture matcher settings.

    shape_scale: crater Gaussian sigma as a fraction of the radius (0.5: the paper's radius / 2).
    clutter: constant mixture term for unexplained detections (1/m^3: per m^2 and per m of diameter).
    heading_noise_per_m: odometry heading error per metre driven (rad/m).
    max_local_sigma_m, max_local_sigma_deg: priors wider than this (1-sigma) use the global search.
    lost_std_m: the status is "lost" while the position standard deviation exceeds this (m).
    max_iter: optimiser iteration limit per update.
    mode_merge_m, mode_merge_deg: two local optima closer than this are one mode.
    coarse_to_fine: when the prior's spread of the predicted detection positions exceeds ``coarse_min_ratio``
        times the median mixture variance, first fit with every Gaussian widened by that spread (the detections'
        marginal over the prior pose), then refine with the true widths from there. This widens the capture range
        of narrow craters to the prior's uncertainty (start-up, recovery; 2: at 0.5 it also fired while tracking
        with 10 m odometry steps and made the 2 km loop diverge). The fit then also starts from the prior mean and
        one sigma around it; distinct optima of similar cost (a multi-modal posterior, e.g. two detections that fit
        two crater pairs) are collapsed into one moment-matched Gaussian instead of the nearest optimum with its
        too-tight Laplace covariance.
    """

    shape_scale: float = 0.5
    clutter: float = 1e-5
    heading_noise_per_m: float = 0.0005
    max_local_sigma_m: float = 10.0
    max_local_sigma_deg: float = 10.0
    lost_std_m: float = 5.0
    max_iter: int = 30
    coarse_to_fine: bool = True
    coarse_min_ratio: float = 2.0
    mode_merge_m: float = 0.25
    mode_merge_deg: float = 0.5
    measurement: MeasurementConfig = field(default_factory=MeasurementConfig)
    global_search: GlobalConfig = field(default_factory=GlobalConfig)


class _MixtureCost:
    """Negative log posterior of the pose and its analytic derivatives for one set of detections."""

    def __init__(self, z: np.ndarray, cat_xy: np.ndarray, log_w: np.ndarray, s2: np.ndarray, clutter: float,
                 prior_mean: np.ndarray, prior_info: np.ndarray, data_weight: float = 1.0) -> None:
        self.z, self.c, self.s2 = z, cat_xy, s2            # (k, 2), (m, 2), (k, m)
        self.log_w = log_w - np.log(2.0 * np.pi * s2)      # (k, m): log weight and Gaussian normaliser
        self.log_clutter = float(np.log(clutter))
        self.mu, self.info, self.alpha = prior_mean, prior_info, data_weight  # alpha: likelihood exponent
        self._key: bytes | None = None

    def _eval(self, th: np.ndarray) -> None:
        """Value, gradient and Hessian at pose ``th`` (m, m, rad), cached for repeated calls at the same point."""
        if self._key == th.tobytes():
            return
        self._key = th.tobytes()
        c, s = np.cos(th[2]), np.sin(th[2])
        rz = self.z @ np.array([[c, s], [-s, c]])           # R z  (k, 2)
        v = rz @ np.array([[0.0, 1.0], [-1.0, 0.0]])        # dR/dphi z = (-(Rz)_y, (Rz)_x)
        u = rz[:, None, :] + th[:2] - self.c[None, :, :]    # (k, m, 2)
        e = self.log_w - 0.5 * (u**2).sum(axis=2) / self.s2
        top = np.maximum(e.max(axis=1), self.log_clutter)
        ee = np.exp(e - top[:, None])
        denom = ee.sum(axis=1) + np.exp(self.log_clutter - top)
        p = ee / denom[:, None]                              # responsibilities (k, m)
        self.p_clutter = np.exp(self.log_clutter - top) / denom
        dth = th - self.mu
        dth[2] = wrap_angle(dth[2])
        self.f = float(-self.alpha * (top + np.log(denom)).sum() + 0.5 * dth @ self.info @ dth)
        g = -np.concatenate([u, (u * v[:, None, :]).sum(axis=2, keepdims=True)], axis=2) / self.s2[..., None]
        gbar = np.einsum("km,kmi->ki", p, g)                 # (k, 3)
        self.grad = -self.alpha * gbar.sum(axis=0) + self.info @ dth
        # Hessian of each e_ab: -(1/S) [[1, 0, v_x], [0, 1, v_y], [v_x, v_y, |v|^2 - u . Rz]]
        hm = np.zeros(g.shape[:2] + (3, 3))
        hm[..., 0, 0] = hm[..., 1, 1] = 1.0
        hm[..., 0, 2] = hm[..., 2, 0] = v[:, None, 0]
        hm[..., 1, 2] = hm[..., 2, 1] = v[:, None, 1]
        hm[..., 2, 2] = (v**2).sum(axis=1)[:, None] - (u * rz[:, None, :]).sum(axis=2)
        hm /= -self.s2[..., None, None]
        outer = np.einsum("km,kmi,kmj->ij", p, g, g) + np.einsum("km,kmij->ij", p, hm)
        self.hess = -self.alpha * (outer - np.einsum("ki,kj->ij", gbar, gbar)) + self.info

    def fun(self, th: np.ndarray) -> tuple[float, np.ndarray]:
        """Cost (nats) and its gradient at ``th``."""
        self._eval(th)
        return self.f, self.grad

    def hessian(self, th: np.ndarray) -> np.ndarray:
        """3x3 Hessian of the cost at ``th``."""
        self._eval(th)
        return self.hess


def _collapse(modes: list[tuple[np.ndarray, np.ndarray, float]]) -> tuple[np.ndarray, np.ndarray]:
    """Moment-matched Gaussian (mean [m, m, rad], 3x3 cov) of the posterior approximated by one Laplace Gaussian
    per mode (mode, covariance, negative log posterior at the mode), each weighted by its probability mass
    exp(-f) sqrt(det cov). One mode: that mode and its covariance."""
    if len(modes) == 1:
        return modes[0][0], modes[0][1]
    f = np.array([m[2] for m in modes])
    logw = -f + 0.5 * np.array([np.linalg.slogdet(m[1])[1] for m in modes])
    w = np.exp(logw - logw.max())
    w /= w.sum()
    ref = modes[int(np.argmax(w))][0]
    d = np.array([m[0] - ref for m in modes])
    d[:, 2] = wrap_angle(d[:, 2])
    mean_d = w @ d
    cov = sum(wi * (m[1] + np.outer(di - mean_d, di - mean_d)) for wi, m, di in zip(w, modes, d))
    mean = ref + mean_d
    mean[2] = wrap_angle(mean[2])
    return mean, cov


class ParametricLocalizer(GlobalSearchHandoff):
    """Gaussian-mixture matcher over (x_m, y_m, heading_rad); same interface as ``ParticleFilter``.

    ``prior``/``prior_sigma``: Gaussian prior (m, m, rad 1-sigma); ``odometry_noise``: 1-sigma odometry error as a
    fraction of the distance driven.
    """

    def __init__(self, cmap: CraterMap, prior: Pose, prior_sigma: tuple[float, float, float],
                 odometry_noise: float = 0.02, config: ParametricConfig | None = None) -> None:
        check_finite("odometry_noise", odometry_noise)
        self.config = config or ParametricConfig()
        self.cmap = cmap
        self.motion = MotionNoise(translation_rel=odometry_noise, heading_per_m=self.config.heading_noise_per_m,
                                  heading_rel=odometry_noise)
        self.mean = prior.as_array()
        self.cov = check_prior(prior, prior_sigma)
        self._n_matched = 0
        self._global: GlobalLocalizer | None = None
        sig = np.asarray(prior_sigma, dtype=np.float64)
        if max(sig[0], sig[1]) > self.config.max_local_sigma_m or sig[2] > np.deg2rad(self.config.max_local_sigma_deg):
            self._global = GlobalLocalizer(cmap, self.mean, self.cov, self.motion, self.config.measurement,
                                           self.config.global_search)

    def set_map(self, cmap: CraterMap) -> None:
        """Swap the crater map (e.g. a new catalog window as the rover moves) keeping the current belief.

        A global search that is still running keeps the map it started with until it converges.
        """
        self.cmap = cmap

    # -- filter steps (predict/update/searching come from GlobalSearchHandoff) ----------------------------------
    def _propagate(self, dx: float, dy: float, dheading: float) -> None:
        """Propagate the Gaussian belief through the motion model (rover-frame increment)."""
        self.mean, self.cov = self.motion.propagate(self.mean, self.cov, dx, dy, dheading)

    def _start_from_fix(self, fix: GlobalFix) -> None:
        """Take an accepted global fix as the Gaussian belief and leave the search."""
        self.mean, self.cov, self._global = fix.start.copy(), fix.start_cov.copy(), None

    def _update_local(self, det: np.ndarray) -> None:
        """Gaussian-mixture fit of checked detections (k, 4) around the current belief."""
        if not len(det):
            return
        cost = self._cost(det)
        if cost is None:
            return
        spread = self._prior_spread_m2(det)
        starts = [self.mean.copy()]
        if self.config.coarse_to_fine and spread > self.config.coarse_min_ratio * float(np.median(cost.s2)):
            starts = [self._solve(self._cost(det, spread), self.mean.copy()), *self._prior_starts()]
        modes = self._distinct([self._laplace(cost, self._solve(cost, x)) for x in starts])
        self.mean, self.cov = _collapse(modes)
        cost.fun(self.mean)  # responsibilities at the reported pose, not at the last optimum tried
        self._n_matched = int(np.count_nonzero(cost.p_clutter < 0.5))

    def _prior_starts(self) -> list[np.ndarray]:
        """The prior mean and the points one sigma from it along the principal axes of its position covariance."""
        evals, evecs = np.linalg.eigh(self.cov[:2, :2])
        out = [self.mean.copy()]
        for k in range(2):
            for sign in (-1.0, 1.0):
                x = self.mean.copy()
                x[:2] += sign * np.sqrt(evals[k]) * evecs[:, k]
                out.append(x)
        return out

    def _laplace(self, cost: _MixtureCost, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        """(mode, Laplace covariance, cost at the mode) for a minimum ``x`` of ``cost``."""
        f, _ = cost.fun(x)
        hess = cost.hessian(x)
        evals, evecs = np.linalg.eigh(0.5 * (hess + hess.T))
        evals = np.maximum(evals, np.linalg.eigvalsh(cost.info)[0])  # never less informed than the prior
        return np.array([x[0], x[1], wrap_angle(x[2])]), (evecs / evals) @ evecs.T, float(f)

    def _distinct(self, modes: list[tuple[np.ndarray, np.ndarray, float]]) -> list[tuple[np.ndarray, np.ndarray, float]]:
        """The modes, dropping any within ``mode_merge_m`` / ``mode_merge_deg`` of a lower-cost one."""
        cfg = self.config
        kept: list[tuple[np.ndarray, np.ndarray, float]] = []
        for m in sorted(modes, key=lambda m: m[2]):
            if all(np.hypot(*(m[0][:2] - k[0][:2])) > cfg.mode_merge_m
                   or abs(wrap_angle(m[0][2] - k[0][2])) > np.deg2rad(cfg.mode_merge_deg) for k in kept):
                kept.append(m)
        return kept

    def _solve(self, cost: _MixtureCost, start: np.ndarray) -> np.ndarray:
        """MAP pose of ``cost`` by trust-region Newton from ``start``."""
        return minimize(cost.fun, start, jac=True, hess=cost.hessian, method="trust-exact",
                        options={"maxiter": self.config.max_iter}).x

    def _prior_spread_m2(self, det: np.ndarray) -> float:
        """Variance (m^2) of a detection's predicted map position under the prior: position plus the lever arm
        of the heading uncertainty at the detections' median range."""
        rng = float(np.median(np.hypot(det[:, 0], det[:, 1])))
        return float(np.linalg.eigvalsh(self.cov[:2, :2])[-1] + rng**2 * self.cov[2, 2])

    def _cost(self, det: np.ndarray, widen_m2: float = 0.0) -> _MixtureCost | None:
        """The mixture cost for ``det`` against the catalog craters within reach of the prior, every Gaussian
        widened by ``widen_m2`` (m^2)."""
        cfg, meas = self.config, self.config.measurement
        sig_pos = float(np.sqrt(np.linalg.eigvalsh(self.cov[:2, :2])[-1]))
        reach = float(np.hypot(det[:, 0], det[:, 1]).max())
        r = reach * (1.0 + 3.0 * np.sqrt(self.cov[2, 2])) + 3.0 * sig_pos + 3.0 * meas.position_sigma_m + 20.0
        idx = self.cmap.query_radius(self.mean[0], self.mean[1], r)
        if not len(idx):
            return None
        d_cat = self.cmap.diameter[idx]
        sig_det = np.where(np.isfinite(det[:, 3]), det[:, 3], meas.position_sigma_m)
        shape = (cfg.shape_scale * 0.5) ** 2
        s2 = (shape * (det[:, 2, None] ** 2 + d_cat[None, :] ** 2) + sig_det[:, None] ** 2
              + self.cmap.sigma[idx][None, :] ** 2 + widen_m2)
        sd = meas.diameter_sigma(d_cat)[None, :]
        log_w = -0.5 * ((det[:, 2, None] - d_cat[None, :]) / sd) ** 2 - np.log(np.sqrt(2.0 * np.pi) * sd)
        alpha = meas.tempering(float(np.median(sig_det)) ** 2, float(np.median(self.cmap.sigma[idx])) ** 2)
        return _MixtureCost(det[:, :2], self.cmap.xy[idx], log_w, s2, cfg.clutter, self.mean.copy(),
                            np.linalg.inv(self.cov), alpha)

    def estimate(self) -> Estimate:
        """MAP pose, Laplace covariance (m^2, m^2, rad^2) and status ("lost" during global search or wide spread)."""
        if self._global is not None:
            mean, cov = self._global.estimate()
            return Estimate(Pose.from_array(mean), cov, "lost")
        lost = np.sqrt(np.linalg.eigvalsh(self.cov[:2, :2])[-1]) > self.config.lost_std_m
        return Estimate(Pose.from_array(self.mean), self.cov.copy(), "lost" if lost else "tracking", self._n_matched)
