"""Parametric (Gaussian-mixture) crater matcher fused with odometry.

Every crater is a 2-D Gaussian with mean at its centre and sigma = ``shape_scale`` x radius (the seed paper's
radius / 2), widened by the detection and catalog position errors. With the detections mapped through a pose
theta, the pose-dependent part of the product approximation of KL(detections || catalog) (Hershey & Olsen 2007)
is the negative log-overlap  sum_a -log(clutter + sum_b w_ab N(R z_a + t; c_b, S_ab)), where w_ab scores the
diameter agreement. Adding the Gaussian odometry prior gives a MAP problem solved with analytic gradient and
Hessian (guarded Newton steps; scipy's trust-region Newton method where a guard fails);
the inverse Hessian at the optimum is the fused covariance, which odometry then propagates to the next step (an
iterated-EKF-like recursion). Only detection-crater pairs that can matter near the prior enter the cost. Wide
priors go through the same global constellation search as the particle filter. Several optima (from the prior, one
sigma around it and detection-on-crater alignments) and the all-clutter hypothesis are moment-matched into one
Gaussian, so a posterior that is really multi-modal, or still mostly the prior, is not reported as one tight mode.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

from onboard.crater_map import CraterMap
from onboard.estimate import Estimate, check_finite, check_prior, position_std_m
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
    max_iter: optimiser iteration limit per update (Newton steps, and trust-region iterations of the fallback).
    step_tol_m, step_tol_rad: Newton iterations stop once a step is below these (m, rad).
    mode_merge_m, mode_merge_deg: two local optima closer than this are one mode.
    gate_sigmas, gate_nats: a detection-crater pair enters the cost only when somewhere within ``gate_sigmas`` prior
        standard deviations of the predicted detection position its term exceeds exp(-gate_nats) x the clutter
        term (see ``ParametricLocalizer._candidates``); the cost then scales with the few plausible pairs, not with
        every crater in reach.
    coarse_to_fine: when the prior's spread of the predicted detection positions exceeds ``coarse_min_ratio``
        times the median mixture variance, first fit with every Gaussian widened by that spread (the detections'
        marginal over the prior pose), then refine with the true widths from there. This widens the capture range
        of narrow craters to the prior's uncertainty (start-up, recovery; 2: at 0.5 it also fired while tracking
        with 10 m odometry steps and made the 2 km loop diverge). The fit then also starts from the prior mean and
        one sigma around it; distinct optima of similar cost (a multi-modal posterior, e.g. two detections that fit
        two crater pairs) are collapsed into one moment-matched Gaussian instead of the nearest optimum with its
        too-tight Laplace covariance.
    pair_starts, pair_gate_sigmas: with coarse-to-fine, also start the fit from each pose that puts one detection
        exactly on one of its candidate craters (prior heading) when that pose lies within ``pair_gate_sigmas`` of
        the prior (Mahalanobis, position); the ``pair_starts`` closest ones (0: none). A prior that is itself wrong
        by 2-3 sigma (a start-up draw, or a belief pulled by a wrong match) otherwise never reaches the pose that
        explains most detections: its basin lies beyond the prior's one-sigma starts, and the nearest optimum
        then explains the one or two detections that agree with the prior, labels the rest clutter, and shrinks
        the covariance around the wrong place (RSIM-like seed 3303: 16-18 m median error, never recovered).
    clutter_hypothesis: also weigh the hypothesis that every detection of the update is clutter (the prior, see
        ``ParametricLocalizer._all_clutter``) into the moment-matched posterior. The Laplace Gaussian of a match
        treats its mixture term as a Gaussian likelihood everywhere, but the tempered term only rises
        (match / clutter)^alpha ~ 20-30x above its clutter floor: with one or two detections the floor keeps
        10-20 % of the posterior mass on the prior, which the Laplace covariance dropped (one wrong guided fit then
        shrank a 2 m prior to 1.1 m around the wrong place, Apollo-like seed 3102). With many matched
        detections its weight vanishes (each one costs it ~alpha x 9 nats).
    """

    shape_scale: float = 0.5
    clutter: float = 1e-5
    heading_noise_per_m: float = 0.0005
    max_local_sigma_m: float = 10.0
    max_local_sigma_deg: float = 10.0
    lost_std_m: float = 5.0
    max_iter: int = 30
    step_tol_m: float = 1e-4
    step_tol_rad: float = 1e-6
    coarse_to_fine: bool = True
    coarse_min_ratio: float = 2.0
    mode_merge_m: float = 0.25
    mode_merge_deg: float = 0.5
    pair_starts: int = 8
    pair_gate_sigmas: float = 3.0
    clutter_hypothesis: bool = True
    gate_sigmas: float = 6.0
    gate_nats: float = 10.0
    measurement: MeasurementConfig = field(default_factory=MeasurementConfig)
    global_search: GlobalConfig = field(default_factory=GlobalConfig)


def _positive_definite_3x3(h: np.ndarray) -> bool:
    """Whether the symmetric 3x3 matrix ``h`` is positive definite (Sylvester: all leading minors > 0)."""
    (a, b, c), (_, d, e), (_, _, f) = h.tolist()
    m2 = a * d - b * b
    return a > 0.0 and m2 > 0.0 and a * (d * f - e * e) - b * (b * f - c * e) + c * (b * e - c * d) > 0.0


def _median(a: np.ndarray) -> float:
    """Median of all elements of ``a`` (NaN-free), without ``np.median``'s overhead on small arrays."""
    v = np.sort(a, axis=None)
    return float(0.5 * (v[(v.size - 1) // 2] + v[v.size // 2]))


class _MixtureCost:
    """Negative log posterior of the pose and its analytic derivatives for one set of detections.

    Every detection a carries its own candidate catalog craters b (padding entries have ``log_w = -inf``).
    """

    def __init__(self, z: np.ndarray, cat_xy: np.ndarray, log_w: np.ndarray, s2: np.ndarray, clutter: float,
                 prior_mean: np.ndarray, prior_info: np.ndarray, data_weight: float | np.ndarray = 1.0) -> None:
        self.zx, self.zy = z[:, 0].copy(), z[:, 1].copy()                  # (k,) rover frame, m
        self.cx, self.cy = cat_xy[..., 0].copy(), cat_xy[..., 1].copy()    # (k, M) map frame, m
        self.median_s2 = _median(s2[np.isfinite(log_w)]) if np.isfinite(log_w).any() else 1.0  # real pairs, m^2
        self.inv_s2 = 1.0 / s2
        self.neg_inv_s2 = -self.inv_s2
        self.log_w = log_w - np.log(2.0 * np.pi * s2)      # (k, M): log weight and Gaussian normaliser
        self.log_clutter = float(np.log(clutter))
        self.mu, self.info = prior_mean, prior_info
        # alpha: likelihood exponent of each detection (k,)
        self.alpha = np.broadcast_to(np.asarray(data_weight, dtype=np.float64), self.zx.shape)
        self._key: bytes | None = None
        self._hess_key: bytes | None = None

    def _eval(self, th: np.ndarray) -> None:
        """Value and gradient at pose ``th`` (m, m, rad), cached for repeated calls at the same point."""
        key = th.tobytes()
        if self._key == key:
            return
        self._key = key
        c, s = math.cos(th[2]), math.sin(th[2])
        rzx, rzy = c * self.zx - s * self.zy, s * self.zx + c * self.zy   # R z (k,); dR/dphi z = (-rzy, rzx)
        ux = (rzx + th[0])[:, None] - self.cx                              # R z + t - c  (k, M)
        uy = (rzy + th[1])[:, None] - self.cy
        e = self.log_w - 0.5 * (ux * ux + uy * uy) * self.inv_s2
        top = np.maximum(e.max(axis=1), self.log_clutter)
        ee = np.exp(e - top[:, None])
        floor = np.exp(self.log_clutter - top)
        denom = ee.sum(axis=1) + floor
        p = ee / denom[:, None]                                            # responsibilities (k, M)
        self.p_clutter = floor / denom
        dth = th - self.mu
        dth[2] = wrap_angle(dth[2])
        self.f = float(-(self.alpha @ (top + np.log(denom))) + 0.5 * dth @ self.info @ dth)
        g = np.empty((3,) + ux.shape)                      # d e_ab / d theta (3, k, M)
        np.multiply(ux, self.neg_inv_s2, out=g[0])
        np.multiply(uy, self.neg_inv_s2, out=g[1])
        np.multiply(uy * rzx[:, None] - ux * rzy[:, None], self.neg_inv_s2, out=g[2])
        gp = g * p
        gbar = gp.sum(axis=2)                                              # (3, k)
        self.grad = -(gbar @ self.alpha) + self.info @ dth
        self._parts = (rzx, rzy, ux, uy, p, g, gp, gbar)

    def fun(self, th: np.ndarray) -> tuple[float, np.ndarray]:
        """Cost (nats) and its gradient at ``th``."""
        self._eval(th)
        return self.f, self.grad

    def hessian(self, th: np.ndarray) -> np.ndarray:
        """3x3 Hessian of the cost at ``th`` (computed only when asked: rejected trial steps need none)."""
        self._eval(th)
        if self._hess_key != self._key:
            self._hess_key = self._key
            rzx, rzy, ux, uy, p, g, gp, gbar = self._parts
            # Hessian of each e_ab: -(1/S) [[1, 0, v_x], [0, 1, v_y], [v_x, v_y, |v|^2 - u . Rz]], v = (-rzy, rzx),
            # contracted with the responsibilities
            q = p * self.inv_s2 * self.alpha[:, None]
            qa = q.sum(axis=1)
            q_sum = float(qa.sum())
            qvx, qvy = -float(qa @ rzy), float(qa @ rzx)
            q22 = float(qa @ (rzx**2 + rzy**2)) - float((q * (ux * rzx[:, None] + uy * rzy[:, None])).sum())
            curv = np.array([[q_sum, 0.0, qvx], [0.0, q_sum, qvy], [qvx, qvy, q22]])
            outer = (gp * self.alpha[:, None]).reshape(3, -1) @ g.reshape(3, -1).T
            self.hess = -(outer - curv - (gbar * self.alpha) @ gbar.T) + self.info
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

    def _update_local(self, det: np.ndarray, sightings: np.ndarray | None = None) -> None:
        """Gaussian-mixture fit of checked detections (k, 4) around the current belief, each detection's mixture
        term raised to its exponent (``MeasurementConfig.sighting_exponents`` of its ``sightings`` count)."""
        if not len(det):
            return
        cost = self._cost(det, sightings)
        if cost is None:
            return
        spread = self._prior_spread_m2(det)
        starts = [self.mean.copy()]
        if self.config.coarse_to_fine and spread > self.config.coarse_min_ratio * cost.median_s2:
            starts = [self._solve(self._cost(det, sightings, spread), self.mean.copy()), *self._prior_starts(),
                      *self._pair_starts(cost)]
        modes = [self._laplace(cost, self._solve(cost, x)) for x in starts]
        if self.config.clutter_hypothesis:
            modes.append(self._all_clutter(cost))
        self.mean, self.cov = _collapse(self._distinct(modes))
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

    def _pair_starts(self, cost: _MixtureCost) -> list[np.ndarray]:
        """Poses (prior heading) that put one detection on one of its candidate craters, at most ``pair_starts``
        of them, those within ``pair_gate_sigmas`` of the prior position (Mahalanobis under the prior position
        covariance plus the heading lever arm of that detection), closest first."""
        cfg = self.config
        if cfg.pair_starts <= 0:
            return []
        c, s = math.cos(self.mean[2]), math.sin(self.mean[2])
        a, b = np.nonzero(np.isfinite(cost.log_w))
        tx = cost.cx[a, b] - (c * cost.zx[a] - s * cost.zy[a])           # translation of each alignment (m)
        ty = cost.cy[a, b] - (s * cost.zx[a] + c * cost.zy[a])
        d = np.column_stack([tx - self.mean[0], ty - self.mean[1]])
        lever2 = (cost.zx[a] ** 2 + cost.zy[a] ** 2) * self.cov[2, 2]
        p = self.cov[:2, :2]
        det2 = (p[0, 0] + lever2) * (p[1, 1] + lever2) - p[0, 1] ** 2    # each 2x2 inverted by hand: (n,)
        maha2 = ((p[1, 1] + lever2) * d[:, 0] ** 2 - 2.0 * p[0, 1] * d[:, 0] * d[:, 1]
                 + (p[0, 0] + lever2) * d[:, 1] ** 2) / det2
        order = np.argsort(maha2)
        order = order[maha2[order] <= cfg.pair_gate_sigmas**2][:cfg.pair_starts]
        return [np.array([tx[i], ty[i], self.mean[2]]) for i in order]

    def _all_clutter(self, cost: _MixtureCost) -> tuple[np.ndarray, np.ndarray, float]:
        """The hypothesis that every detection is clutter as a mode: the prior itself, with the cost of clutter
        terms only (its posterior mass exp(-f) sqrt(det cov) is then comparable with the Laplace modes'). A fitted
        optimum within ``mode_merge_m`` of the prior mean has the lower cost and absorbs it (``_distinct``)."""
        return self.mean.copy(), self.cov.copy(), -float(cost.alpha.sum()) * cost.log_clutter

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
        """MAP pose of ``cost`` from ``start``: guarded Newton steps, else scipy's trust-region Newton method.

        The posterior is locally convex around a tracking prior, where plain Newton converges in ~3 steps. scipy's
        trust-region driver reaches the same point (to 1e-5 m on the benchmark) but spends ~0.8 ms of Python per
        iteration on a 3-parameter problem, more than the cost evaluations, so it is the fallback: it runs whenever
        a Newton step meets a Hessian that is not positive definite, fails to lower the cost, or the steps do not
        settle within ``max_iter``.
        """
        x = self._newton(cost, start)
        if x is not None:
            return x
        return minimize(cost.fun, start, jac=True, hess=cost.hessian, method="trust-exact",
                        options={"maxiter": self.config.max_iter}).x

    def _newton(self, cost: _MixtureCost, start: np.ndarray) -> np.ndarray | None:
        """Newton iterations from ``start`` while each lowers the cost at a positive-definite Hessian; the last
        point once the step from it is below ``step_tol_m`` / ``step_tol_rad``, None when a guard fails first."""
        cfg = self.config
        x = start.copy()
        f, g = cost.fun(x)
        for _ in range(cfg.max_iter):
            hess = cost.hessian(x)
            if not _positive_definite_3x3(hess):
                return None
            step = np.linalg.solve(hess, g)
            if np.abs(step[:2]).max() <= cfg.step_tol_m and abs(step[2]) <= cfg.step_tol_rad:
                return x   # converged; x (within the tolerance of the optimum) has its derivatives cached
            f_new, g_new = cost.fun(x - step)
            if not f_new <= f:
                return None
            x, f, g = x - step, f_new, g_new
        return None

    def _prior_spread_m2(self, det: np.ndarray) -> float:
        """Variance (m^2) of a detection's predicted map position under the prior: position plus the lever arm
        of the heading uncertainty at the detections' median range."""
        rng = _median(np.hypot(det[:, 0], det[:, 1]))
        return position_std_m(self.cov) ** 2 + rng**2 * float(self.cov[2, 2])

    def _cost(self, det: np.ndarray, sightings: np.ndarray | None = None, widen_m2: float = 0.0
              ) -> _MixtureCost | None:
        """The mixture cost for ``det`` (with their ``sightings`` counts, or None) against the catalog craters
        within reach of the prior, every Gaussian widened by ``widen_m2`` (m^2)."""
        cfg, meas = self.config, self.config.measurement
        sig_pos = position_std_m(self.cov)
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
        alpha = meas.sighting_exponents(_median(sig_det) ** 2, _median(self.cmap.sigma[idx]) ** 2, sightings)
        cat_xy, log_w, s2 = self._candidates(det[:, :2], self.cmap.xy[idx], log_w, s2)
        return _MixtureCost(det[:, :2], cat_xy, log_w, s2, cfg.clutter, self.mean.copy(),
                            np.linalg.inv(self.cov), alpha)

    def _candidates(self, z: np.ndarray, cat_xy: np.ndarray, log_w: np.ndarray, s2: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per detection, the catalog craters that can matter anywhere within ``gate_sigmas`` of the prior.

        ``z`` (k, 2) detections (rover frame, m), ``cat_xy`` (m, 2) catalog centres (map frame, m), ``log_w`` and
        ``s2`` (k, m) pair log weights and variances (m^2). A pair is dropped when, even at its closest over the
        gate (prior position spread plus the heading lever arm of the detection), its mixture term stays below
        ``exp(-gate_nats)`` times the clutter term that every denominator contains, so the cost and its derivatives
        change by less than that fraction inside the gate (and only rise outside it). Returns (k, M, 2) centres and
        (k, M) log weights (-inf pads) and variances, M the most candidates any detection keeps (at least 1).
        """
        cfg = self.config
        c, s = math.cos(self.mean[2]), math.sin(self.mean[2])
        px = self.mean[0] + c * z[:, 0] - s * z[:, 1]                  # predicted map positions (k,)
        py = self.mean[1] + s * z[:, 0] + c * z[:, 1]
        lever2 = (z[:, 0] ** 2 + z[:, 1] ** 2) * self.cov[2, 2]
        allow = cfg.gate_sigmas * np.sqrt(position_std_m(self.cov) ** 2 + lever2)
        dist = np.hypot(px[:, None] - cat_xy[:, 0], py[:, None] - cat_xy[:, 1])
        gap = np.maximum(dist - allow[:, None], 0.0)
        a, b = np.nonzero(log_w - np.log(2.0 * np.pi * s2) - 0.5 * gap**2 / s2 > np.log(cfg.clutter) - cfg.gate_nats)
        counts = np.bincount(a, minlength=len(z))
        slot = np.arange(len(a)) - (np.cumsum(counts) - counts)[a]      # rank of each kept pair in its row
        m = max(int(counts.max()), 1)
        out_xy, out_w, out_s2 = np.zeros((len(z), m, 2)), np.full((len(z), m), -np.inf), np.ones((len(z), m))
        out_xy[a, slot], out_w[a, slot], out_s2[a, slot] = cat_xy[b], log_w[a, b], s2[a, b]
        return out_xy, out_w, out_s2

    def estimate(self) -> Estimate:
        """MAP pose, Laplace covariance (m^2, m^2, rad^2) and status ("lost" during global search or wide spread)."""
        if self._global is not None:
            mean, cov = self._global.estimate()
            return Estimate(Pose.from_array(mean), cov, "lost")
        lost = position_std_m(self.cov) > self.config.lost_std_m
        return Estimate(Pose.from_array(self.mean), self.cov.copy(), "lost" if lost else "tracking", self._n_matched)
