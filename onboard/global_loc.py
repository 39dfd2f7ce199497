"""Global localization by constellation matching of detections accumulated over a short drive.

While the pose prior is too wide for a particle cloud (or a local optimiser) the rover dead-reckons, stores its
inputs and its detections (in the odometry frame) for the last ``window_m`` metres, and clusters repeated
sightings of the same crater (false detections rarely repeat). It then searches the rigid correction
odometry frame -> map frame inside the prior: a Hough vote over heading offsets and translations from all
diameter-compatible (cluster, catalog crater) pairs, then an iterated association + rigid least-squares
refinement of the best peaks, each scored by the log-likelihood ratio of its matches against chance
alignments. A fix is accepted only when the best hypothesis scores enough and clearly beats every distinct
alternative; the estimator then re-runs the stored window from the corrected start pose, so nothing seen while
lost is wasted.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from onboard.crater_map import CraterMap
from onboard.crb import crb
from onboard.geometry import Pose, rotation, rover_to_map, wrap_angle
from onboard.likelihood_field import MeasurementConfig
from onboard.motion import MotionNoise


@dataclass(frozen=True)
class GlobalConfig:
    """Constellation search settings.

    window_m: drive distance whose detections are kept (m). attempt_every_m: drive between search attempts (m).
    cluster_radius_m: sightings closer than this (odometry frame, m) with compatible diameters are one crater.
    min_sightings: sightings a cluster needs to take part. heading_step_deg: heading grid of the vote (deg).
    vote_bin_m: translation bin of the vote (m). n_peaks: hypotheses refined per attempt.
    gate_m: association gate of the refinement (m). drift_sigma_m: odometry drift inside the window (1-sigma, m).
    A hypothesis scores the summed log-likelihood ratio (match vs. chance alignment with a catalog crater of
    compatible diameter) of its matched clusters. min_score: nats the accepted fix needs; min_matches: clusters
    it must match; min_margin: nats by which it must beat the best distinct hypothesis (>= 10 m or 3 deg away).
    fix_inflation: factor on the fix covariance from the Cramer-Rao bound (covers odometry drift in the window).
    """

    window_m: float = 250.0
    attempt_every_m: float = 5.0
    cluster_radius_m: float = 4.0
    min_sightings: int = 2
    heading_step_deg: float = 1.0
    vote_bin_m: float = 2.0
    n_peaks: int = 12
    gate_m: float = 4.0
    drift_sigma_m: float = 1.0
    min_score: float = 20.0
    min_matches: int = 3
    min_margin: float = 8.0
    fix_inflation: float = 4.0


class _Hypothesis(NamedTuple):
    """A refined correction: log-likelihood-ratio score (nats), heading offset (rad), translation (m), matches."""

    score: float
    dheading: float
    t: np.ndarray
    clusters: np.ndarray
    craters: np.ndarray


class _Event(NamedTuple):
    """One stored filter input: odometer (m) and odometry-frame pose before it, and an increment or detections."""

    odometer: float
    pose: np.ndarray
    increment: np.ndarray | None
    det: np.ndarray | None


class GlobalFix(NamedTuple):
    """An accepted global fix.

    pose, cov: current pose (m, m, rad) and covariance. start, start_cov: the same fix stated at the start of the
    stored window, and ``replay``: the (increment, detections) inputs since then, in order (one of the two is None),
    so an estimator can re-run the window from ``start`` and keep everything it saw while lost.
    """

    pose: np.ndarray
    cov: np.ndarray
    start: np.ndarray
    start_cov: np.ndarray
    replay: list[tuple[np.ndarray | None, np.ndarray | None]]


class _MatchScorer:
    """Log-likelihood ratio of "cluster i is catalog crater j" against a chance alignment with any catalog crater
    of compatible diameter (uniform over the searched ``area_m2``)."""

    def __init__(self, cl: np.ndarray, cat_d: np.ndarray, area_m2: float, meas: MeasurementConfig,
                 drift_sigma_m: float) -> None:
        self.cl_d = cl[:, 2]
        sd = meas.diameter_sigma(cat_d)
        self.log_pd = (-0.5 * ((self.cl_d[:, None] - cat_d[None, :]) / sd) ** 2
                       - np.log(np.sqrt(2.0 * np.pi) * sd))                      # (clusters, craters)
        self.log_base = np.log(np.exp(self.log_pd).sum(axis=1) / area_m2 + 1e-300)
        self.var = meas.position_sigma_m**2 / cl[:, 3] + drift_sigma_m**2      # cluster centre variance, m^2

    def llr(self, dist: np.ndarray, i: np.ndarray, j: np.ndarray) -> np.ndarray:
        """LLR (nats) of pairs (i, j) (broadcasting index arrays) whose centres are ``dist`` metres apart."""
        var = self.var[i]
        return -0.5 * dist**2 / var - np.log(2.0 * np.pi * var) + self.log_pd[i, j] - self.log_base[i]


class GlobalLocalizer:
    """Dead-reckons from a wide Gaussian prior and searches the catalog for an absolute fix; see module docstring."""

    def __init__(self, cmap: CraterMap, prior_mean: np.ndarray, prior_cov: np.ndarray, motion: MotionNoise,
                 measurement: MeasurementConfig, config: GlobalConfig) -> None:
        self._cmap = cmap
        self._motion = motion
        self._meas = measurement
        self.config = config
        self.mean = np.array(prior_mean, dtype=np.float64)  # dead-reckoned pose = the odometry frame's rover pose
        self.cov = np.array(prior_cov, dtype=np.float64)
        self._odometer = 0.0
        self._last_attempt = -np.inf
        self._events: deque[_Event] = deque()

    def predict(self, dx: float, dy: float, dheading: float) -> None:
        """Dead-reckon through an odometry increment (rover frame: m, m, rad)."""
        self._events.append(_Event(self._odometer, self.mean.copy(), np.array([dx, dy, dheading]), None))
        self.mean, self.cov = self._motion.propagate(self.mean, self.cov, dx, dy, dheading)
        self._odometer += float(np.hypot(dx, dy))

    def update(self, det: np.ndarray) -> GlobalFix | None:
        """Store checked detections (k, 4) and try a fix; returns the accepted fix, if any."""
        if len(det):
            self._events.append(_Event(self._odometer, self.mean.copy(), None, det))
        while self._events and self._odometer - self._events[0].odometer > self.config.window_m:
            self._events.popleft()
        if self._odometer - self._last_attempt < self.config.attempt_every_m:
            return None
        self._last_attempt = self._odometer
        return self._attempt()

    def _clusters(self) -> np.ndarray:
        """(m, 4) clusters of repeated sightings: x_odom, y_odom, mean diameter, sightings."""
        seen = [np.column_stack([rover_to_map(Pose.from_array(e.pose), e.det[:, :2]), e.det[:, 2:4]])
                for e in self._events if e.det is not None]
        if not seen:
            return np.zeros((0, 4))
        pts = np.concatenate(seen)
        pairs = cKDTree(pts[:, :2]).query_pairs(self.config.cluster_radius_m, output_type="ndarray")
        d = pts[:, 2]
        ok = np.abs(d[pairs[:, 0]] - d[pairs[:, 1]]) < 3.0 * self._meas.diameter_sigma(np.maximum(d[pairs[:, 0]],
                                                                                                     d[pairs[:, 1]]))
        pairs = pairs[ok]
        graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(pts), len(pts)))
        n, label = connected_components(graph, directed=False)
        count = np.bincount(label, minlength=n).astype(np.float64)
        cl = np.column_stack([np.bincount(label, pts[:, i], n) / count for i in range(3)] + [count])
        return cl[count >= self.config.min_sightings]

    def _attempt(self) -> GlobalFix | None:
        """One constellation search over the prior; the fix when a hypothesis is accepted."""
        cfg = self.config
        cl = self._clusters()
        if len(cl) < cfg.min_matches:
            return None
        pivot = self.mean[:2]
        sig_t = np.sqrt(np.diag(self.cov)[:2]).max()
        sig_h = float(np.sqrt(self.cov[2, 2]))
        reach_t = 3.0 * sig_t + cfg.vote_bin_m
        rel = cl[:, :2] - pivot
        arm = float(np.hypot(rel[:, 0], rel[:, 1]).max())
        extent = arm + reach_t + cfg.gate_m
        cand = self._cmap.query_bbox(pivot[0] - extent, pivot[1] - extent, pivot[0] + extent, pivot[1] + extent)
        if len(cand) < cfg.min_matches:
            return None
        cat_xy, cat_d = self._cmap.xy[cand], self._cmap.diameter[cand]
        scorer = _MatchScorer(cl, cat_d, (2.0 * extent) ** 2, self._meas, cfg.drift_sigma_m)
        vote = np.maximum(scorer.llr(np.zeros((len(cl), 1)) + np.sqrt(scorer.var)[:, None],
                                     np.arange(len(cl))[:, None], np.arange(len(cand))[None, :]), 0.0)
        ii, jj = np.nonzero(vote > 0.0)
        if len(ii) < cfg.min_matches:
            return None
        # heading grid fine enough that the farthest cluster moves less than half a vote bin per step
        step = min(np.deg2rad(cfg.heading_step_deg), 0.5 * cfg.vote_bin_m / max(arm, 1.0))
        half = min(3.0 * sig_h, np.pi)
        nbin = int(np.ceil(2 * reach_t / cfg.vote_bin_m)) + 1
        peaks = []  # (votes, dheading, tx, ty)
        for dh in np.arange(-half, half + 1e-12, step):
            t = cat_xy[jj] - pivot - rel[ii] @ rotation(dh).T
            b = np.floor((t + reach_t) / cfg.vote_bin_m).astype(np.int64)
            ok = np.all((b >= 0) & (b < nbin), axis=1)
            if not ok.any():
                continue
            h = np.bincount(b[ok, 1] * nbin + b[ok, 0], vote[ii[ok], jj[ok]], nbin * nbin).reshape(nbin, nbin)
            h2 = h[:-1, :-1] + h[1:, :-1] + h[:-1, 1:] + h[1:, 1:]
            r, c = np.unravel_index(int(np.argmax(h2)), h2.shape)
            peaks.append((h2[r, c], dh, (c + 1) * cfg.vote_bin_m - reach_t, (r + 1) * cfg.vote_bin_m - reach_t))
        peaks.sort(key=lambda p: -p[0])
        tree = cKDTree(cat_xy)
        hyps = [self._refine(scorer, tree, cat_xy, rel, pivot, dh, np.array([tx, ty]))
                for _, dh, tx, ty in peaks[:cfg.n_peaks]]
        hyps.sort(key=lambda h: -h.score)
        if not hyps or hyps[0].score < cfg.min_score or len(hyps[0].clusters) < cfg.min_matches:
            return None
        best = hyps[0]
        rival = max((h.score for h in hyps[1:] if np.hypot(*(h.t - best.t)) > 10.0
                     or abs(wrap_angle(h.dheading - best.dheading)) > np.deg2rad(3.0)), default=0.0)
        if best.score - rival < cfg.min_margin:
            return None
        return self._fix(cl, best)

    def _refine(self, scorer: _MatchScorer, tree: cKDTree, cat_xy: np.ndarray, rel: np.ndarray, pivot: np.ndarray,
                dh: float, t: np.ndarray) -> _Hypothesis:
        """Iterated best-match association and 2-D rigid (Kabsch) fit of the clusters onto the catalog."""
        hyp = _Hypothesis(0.0, dh, t, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
        rows = np.arange(len(rel))[:, None]
        for _ in range(4):
            dist, j = tree.query(rel @ rotation(dh).T + pivot + t, k=4, distance_upper_bound=self.config.gate_m)
            ok = np.isfinite(dist)
            j = np.where(ok, j, 0)
            llr = np.where(ok, scorer.llr(np.where(ok, dist, 0.0), rows, j), -np.inf)
            k = np.argmax(llr, axis=1)
            best = llr[rows[:, 0], k]
            ci = np.nonzero(best > 0.0)[0]
            cj = j[ci, k[ci]]
            hyp = _Hypothesis(float(best[ci].sum()), dh, t, ci, cj)
            if len(ci) < 2:
                break
            a, b = rel[ci], cat_xy[cj] - pivot
            am, bm = a.mean(axis=0), b.mean(axis=0)
            m = (a - am).T @ (b - bm)
            dh = float(np.arctan2(m[0, 1] - m[1, 0], m[0, 0] + m[1, 1]))
            t = bm - am @ rotation(dh).T
        return hyp

    def _fix(self, cl: np.ndarray, hyp: _Hypothesis) -> GlobalFix:
        """The fix implied by an accepted hypothesis on clusters ``cl``, restated at the start of the window."""
        dh, t, ci = hyp.dheading, hyp.t, hyp.clusters
        pivot = self.mean[:2]
        pose = np.array([pivot[0] + t[0], pivot[1] + t[1], wrap_angle(self.mean[2] + dh)])
        matched_map = (cl[ci, :2] - pivot) @ rotation(dh).T + pose[:2]
        sig = self._meas.position_sigma_m / np.sqrt(cl[ci, 3])
        cov = crb(Pose.from_array(pose), matched_map, sig) * self.config.fix_inflation
        first = self._events[0].pose
        arm = (first[:2] - pivot) @ rotation(dh).T
        jac = np.array([[1.0, 0.0, -arm[1]], [0.0, 1.0, arm[0]], [0.0, 0.0, 1.0]])
        start = np.array([*(arm + pivot + t), wrap_angle(first[2] + dh)])
        return GlobalFix(pose, cov, start, jac @ cov @ jac.T, [(e.increment, e.det) for e in self._events])

    def estimate(self) -> tuple[np.ndarray, np.ndarray]:
        """Dead-reckoned pose (m, m, rad) and its 3x3 covariance while no fix is accepted."""
        return self.mean.copy(), self.cov.copy()
