"""Fit a parametric simple-crater height model to the points around candidates (many candidates at once).

Model (heights relative to the local ground model, ``r`` = distance from the centre, ``R`` = rim radius,
``h`` = rim-to-floor depth, ``k`` = rim height / depth):
    inside  (r < R): z0 - (1 - k) h + h (r / R)^2          (paraboloid bowl rising to the rim crest)
    outside (r >= R): z0 + k h (R / r)^3                   (ejecta blanket decaying with distance)
The fit uses every point near the candidate, ground and rim included, so it works from partial arcs, from
the far wall alone (near rim occluded or outside the field of view) and when the crater fills the view.
Points are weighted by their height noise and a soft-L1 loss limits the pull of boulders and outliers.

All candidates of a scan are solved together by one vectorised, iteratively re-weighted Levenberg-Marquardt
(numpy arrays of shape (candidates, points)): a per-candidate scipy solve costs ~5 ms of call overhead, which
is most of a lidar cycle's budget when a scan has 20-40 candidates.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class RimFitConfig:
    """Parameters of the crater model fit.

    rim_ratio: rim height as a fraction of the rim-to-floor depth (fresh simple craters: ~0.2).
    support_factor: points within support_factor * R (+ support_margin_m) of the centre enter the fit.
    loss_scale: soft-L1 scale in units of each point's noise sigma.
    max_iterations: Levenberg-Marquardt iterations per support selection; tol: relative step that counts as
        converged.
    support_rounds: the support is re-selected around the current solution this many times in all.
    max_points: larger supports are thinned by a regular stride to this many points (speed).
    min_points: a candidate with fewer supporting points is not fitted.
    depth_prior_ratio / depth_prior_sigma: weak prior on depth / D (one soft-L1 pseudo-observation): a crater seen
        only on its far rim or through one ring constrains its depth poorly, and without the prior such fits run
        to implausible depths instead of settling at a typical bowl.
    radius_scale: the reported rim radius is the model's best radius times this factor. The model's crest is
        sharp, a real (and the simulator's) rim is rounded (Gaussian width ~0.1-0.15 R at degradation 0.3), which
        pulls the sharp-crest radius a few % inwards (-2 to -7 % for 5-20 m craters); calibrated on the tuning
        seeds of ``make bench-onboard``.
    sigma_floor_m / sigma_floor_frac: floor on the reported 1-sigma centre error (model mismatch), metres
        plus a fraction of the radius.
    runaway_factor: a start stops iterating (and takes no further support round) once its radius exceeds
        f x its upper bound or its centre lies farther than f x (2 R0 + 2 m) from the start: it would end
        rejected (radius at its bound, or a runaway centre) and only costs solver time (such radii run to
        hundreds of metres). f = 2 changed 3 of 144 held-out KPP detection sets (fits that left and came
        back), f = 3 none. No lower radius limit: a stereo fit that shrank below a third of its lower bound in
        the first round grew into a 20 m crater in the second.
    """

    rim_ratio: float = 0.2
    support_factor: float = 1.8
    support_margin_m: float = 1.0
    loss_scale: float = 3.0
    max_iterations: int = 30
    tol: float = 1e-4
    support_rounds: int = 2
    max_points: int = 300
    min_points: int = 12
    depth_prior_ratio: float = 0.15
    depth_prior_sigma: float = 0.08
    radius_scale: float = 1.04
    sigma_floor_m: float = 0.3
    sigma_floor_frac: float = 0.05
    runaway_factor: float = 3.0


@dataclass(frozen=True)
class RimFit:
    """One fitted crater: centre (m, rover frame), rim radius R (m), rim-to-floor depth (m), ground offset z0 (m),
    fit score (soft-L1 cost of the flat-ground model minus that of the crater model), 1-sigma centre and radius
    errors (m), the number of points that lie inside the fitted rim, the number of observations (points or
    free-space samples) within half the radius of the centre (``n_core``: zero when the sensor never saw the
    middle of the bowl, e.g. a fit to the unobserved disc around the lidar), and whether the radius ended on one
    of its bounds (the crater is then not of the size searched for)."""

    cx: float
    cy: float
    radius: float
    depth: float
    z0: float
    score: float
    sigma_xy: float
    sigma_radius: float
    n_inside: int
    n_core: int
    n_points: int
    at_bound: bool


def crater_profile(r: np.ndarray, radius: np.ndarray | float, depth: np.ndarray | float,
                   rim_ratio: float) -> np.ndarray:
    """Model height (m) relative to the ground at distance ``r`` (m) from the centre of a crater."""
    rr = np.asarray(r, float) / radius
    ro = 1.0 / np.maximum(rr, 1.0)
    return np.where(rr < 1.0, depth * (rr * rr - (1.0 - rim_ratio)), rim_ratio * depth * ro * ro * ro)


@dataclass
class _Batch:
    """Padded support of K candidates: (K, P) point arrays, a validity mask and the cap on each normalised residual
    (0 for free-space bounds, which only say the terrain lies below them; +inf for points)."""

    x: np.ndarray
    y: np.ndarray
    dz: np.ndarray
    inv_s: np.ndarray
    bound: np.ndarray
    mask: np.ndarray
    cap: np.ndarray

    def take(self, k: np.ndarray) -> _Batch:
        """The rows ``k`` of every array (the batch itself when ``k`` selects all rows in order)."""
        if len(k) == len(self.x):
            return self
        return _Batch(self.x[k], self.y[k], self.dz[k], self.inv_s[k], self.bound[k], self.mask[k], self.cap[k])


def _gather(tree: cKDTree, x: np.ndarray, y: np.ndarray, dz: np.ndarray, inv_s: np.ndarray, bound: np.ndarray,
            theta: np.ndarray, config: RimFitConfig) -> _Batch:
    """Support points of every candidate ``theta`` (K, 5), thinned to ``max_points`` by a regular stride."""
    radii = config.support_factor * theta[:, 2] + config.support_margin_m
    lists = tree.query_ball_point(theta[:, :2], radii, return_sorted=True)
    sel = [np.asarray(idx, dtype=np.int64)[::max(1, -(-len(idx) // config.max_points))] for idx in lists]
    p = max([len(s) for s in sel] + [1])
    index = np.zeros((len(sel), p), dtype=np.int64)
    mask = np.zeros((len(sel), p), dtype=bool)
    for k, s in enumerate(sel):
        index[k, :len(s)], mask[k, :len(s)] = s, True
    is_bound = bound[index]
    return _Batch(x[index], y[index], dz[index], inv_s[index] * mask, is_bound, mask, np.where(is_bound, 0.0, np.inf))


def _masked_quantile(values: np.ndarray, mask: np.ndarray, q: float, empty: float) -> np.ndarray:
    """Per-row ``q``-quantile (linear interpolation, as ``np.quantile``) of ``values`` (K, P) where ``mask``;
    ``empty`` for rows without a valid entry."""
    n = mask.sum(axis=1)
    filler = np.where(n > 0, np.inf, empty)[:, None]          # invalid entries sort last; empty rows read empty
    ranked = np.sort(np.where(mask, values, filler), axis=1)
    last = np.maximum(n - 1, 0)
    pos = q * last
    lo = np.floor(pos).astype(np.int64)
    hi = np.minimum(lo + 1, last)
    rows = np.arange(len(values))
    a, b = ranked[rows, lo], ranked[rows, hi]
    return a + (pos - lo) * (b - a)


def _residuals(theta: np.ndarray, b: _Batch, rim_ratio: float) -> np.ndarray:
    """Normalised height residuals (K, P); free-space bounds count only when violated, padding is zero."""
    r = np.hypot(b.x - theta[:, 0:1], b.y - theta[:, 1:2])
    e = (b.dz - theta[:, 4:5] - crater_profile(r, theta[:, 2:3], theta[:, 3:4], rim_ratio)) * b.inv_s
    return np.where(b.bound, np.minimum(e, 0.0), e)


def _soft_l1(e: np.ndarray, scale: float) -> np.ndarray:
    """Soft-L1 cost per candidate (row) of normalised residuals ``e`` (scipy's definition)."""
    return scale ** 2 * np.sum(np.sqrt(1.0 + (e / scale) ** 2) - 1.0, axis=-1)


def _depth_prior(theta: np.ndarray, config: RimFitConfig) -> tuple[np.ndarray, np.ndarray]:
    """Normalised depth / D prior residual (K,) and its derivative d residual / d theta (K, 5)."""
    radius, depth = theta[:, 2], theta[:, 3]
    inv = 1.0 / (2.0 * config.depth_prior_sigma * radius)
    jac = np.zeros((len(theta), 5))
    jac[:, 2], jac[:, 3] = -depth * inv / radius, inv
    return depth * inv - config.depth_prior_ratio / config.depth_prior_sigma, jac


@dataclass
class _Linearisation:
    """The fit's state at ``theta`` (K, 5): normalised residuals ``e`` (K, P), soft-L1 cost (K,) with the depth
    prior, and the IRLS-weighted normal matrix J^T W J (K, 5, 5) and gradient J^T W e (K, 5)."""

    e: np.ndarray
    cost: np.ndarray
    normal: np.ndarray
    grad: np.ndarray

    def update(self, k: np.ndarray, other: _Linearisation, sel: np.ndarray) -> None:
        """Take rows ``sel`` of ``other`` (a linearisation of the rows ``k``) into rows ``k[sel]``."""
        kb = k[sel]
        self.e[kb], self.cost[kb] = other.e[sel], other.cost[sel]
        self.normal[kb], self.grad[kb] = other.normal[sel], other.grad[sel]


def _linearise(theta: np.ndarray, b: _Batch, config: RimFitConfig) -> _Linearisation:
    """Residuals, cost, Jacobian and IRLS normal equations at ``theta`` (K, 5) in one pass over the support.

    Model height f = z0 + depth * s(u) with u = (r / R)^2 and the profile shape s = min(u - 1, 0) + k (1 / max(u,
    1))^1.5 (``crater_profile`` / depth); a point's residual is e = (dz - f) / sigma (free-space bounds: min(e, 0)),
    its Jacobian row -df/dtheta / sigma where the point counts (real points always, bounds when violated). The
    rows are formed with sqrt(IRLS weight) and without their per-candidate factors (depth / R^2 on the centre,
    depth / R on the radius), which scale the 5 x 5 system afterwards; no branch per point.
    """
    k_rim, scale = config.rim_ratio, config.loss_scale
    radius, depth = theta[:, 2:3], theta[:, 3:4]
    ux, uy = b.x - theta[:, 0:1], b.y - theta[:, 1:2]
    u = (ux * ux + uy * uy) / (radius * radius)                       # (r / R)^2
    inside = u < 1.0
    far = np.maximum(u, 1.0)                                          # 1 inside the rim
    ro3 = 1.0 / (far * np.sqrt(far))                                  # (R / r)^3 outside, 1 inside
    shape = np.minimum(u - 1.0, 0.0) + k_rim * ro3                    # d f / d depth
    e = (b.dz - theta[:, 4:5] - depth * shape) * b.inv_s
    np.minimum(e, b.cap, out=e)
    soft = np.sqrt(1.0 + (e * e) * (1.0 / scale ** 2))               # 1 / IRLS weight
    cost = scale ** 2 * np.sum(soft - 1.0, axis=1)
    sw = 1.0 / np.sqrt(soft)                                          # sqrt(IRLS weight)
    sa = sw * b.inv_s * (e < b.cap)                                   # weighted |d e / d f| where the point counts
    rows = np.empty((len(theta), 5, b.x.shape[1]))
    # d f / d r / r = depth / R^2 * (2 inside, -3 k (R / r)^5 outside); d f / d R = depth / R * (-2 u, 3 k ro3)
    qa = sa * (inside * (2.0 + 3.0 * k_rim) - (3.0 * k_rim) * (ro3 / far))
    np.multiply(qa, ux, out=rows[:, 0])
    np.multiply(qa, uy, out=rows[:, 1])
    np.multiply(sa, 3.0 * k_rim * ro3 - inside * (2.0 * u + 3.0 * k_rim), out=rows[:, 2])
    np.multiply(sa, shape, out=rows[:, 3])
    rows[:, 4] = sa
    factor = np.column_stack([depth / radius ** 2, depth / radius ** 2, -depth / radius,
                              -np.ones(len(theta)), -np.ones(len(theta))])    # d e / d theta = factor * rows / sw
    normal = (rows @ np.swapaxes(rows, 1, 2)) * (factor[:, :, None] * factor[:, None, :])
    grad = (rows @ (sw * e)[..., None])[..., 0] * factor
    e_p, j_p = _depth_prior(theta, config)
    w_p = 1.0 / np.sqrt(1.0 + (e_p / scale) ** 2)
    normal += (w_p[:, None, None] * j_p[:, :, None]) * j_p[:, None, :]
    grad += (w_p * e_p)[:, None] * j_p
    cost += scale ** 2 * (1.0 / w_p - 1.0)
    return _Linearisation(e, cost, normal, grad)


@dataclass(frozen=True)
class _Reach:
    """Where a fit may wander before it stops as a certain reject (``RimFitConfig.runaway_factor``): largest
    radius (K,, m), start centres (K, 2, m) and the largest centre displacement (K,, m)."""

    radius: np.ndarray
    start: np.ndarray
    centre: np.ndarray

    def take(self, k: np.ndarray) -> _Reach:
        """The rows ``k``."""
        return _Reach(self.radius[k], self.start[k], self.centre[k])

    def holds(self, theta: np.ndarray) -> np.ndarray:
        """Bool (K,): whether each fit ``theta`` (K, 5) is still within reach."""
        moved = np.hypot(theta[:, 0] - self.start[:, 0], theta[:, 1] - self.start[:, 1])
        return (theta[:, 2] <= self.radius) & (moved <= self.centre)


def _solve(theta: np.ndarray, b: _Batch, config: RimFitConfig,
           reach: _Reach) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Robust (soft-L1) Levenberg-Marquardt from ``theta`` (K, 5) = (cx, cy, R, depth, z0), all candidates at once.

    Each iteration solves the re-weighted normal equations (IRLS weights 1 / sqrt(1 + (e / scale)^2)) with a
    per-candidate damping that shrinks after a step lowering the soft-L1 cost and grows after a rejected one; the
    trial point is linearised in the same pass that computes its cost, so an accepted step needs no second pass.
    A fit that leaves its ``reach`` stops where it is.
    Returns (theta, normalised residuals, weighted normal matrix J^T W J), all at the solution.
    """
    theta = theta.copy()
    lam = np.full(len(theta), 1e-2)
    state = _linearise(theta, b, config)
    active = reach.holds(theta)
    eye = np.eye(5)
    for _ in range(config.max_iterations):
        k = np.flatnonzero(active)
        if not len(k):
            break
        a = state.normal[k]
        diag = np.diagonal(a, axis1=1, axis2=2) + 1e-9
        damped = a + (lam[k, None, None] * diag[:, :, None] + 1e-6) * eye
        step = -np.linalg.solve(damped, state.grad[k][..., None])[..., 0]
        trial = theta[k] + step
        trial[:, 2:4] = np.abs(trial[:, 2:4])
        lin = _linearise(trial, b.take(k), config)
        better = lin.cost < state.cost[k]
        theta[k[better]] = trial[better]
        state.update(k, lin, better)
        lam[k] = np.where(better, np.maximum(lam[k] * 0.3, 1e-7), lam[k] * 5.0)
        small = np.max(np.abs(step) / (1.0 + np.abs(theta[k])), axis=1) < config.tol
        active[k] = ~((better & small) | (lam[k] > 1e6)) & reach.take(k).holds(theta[k])
    return theta, state.e, state.normal


def fit_craters(x: np.ndarray, y: np.ndarray, dz: np.ndarray, sigma: np.ndarray, bound: np.ndarray,
                inits: np.ndarray, radius_bounds: np.ndarray, config: RimFitConfig = RimFitConfig(),
                tree: cKDTree | None = None) -> list[RimFit | None]:
    """Fit the crater model around every start of ``inits`` (K, 3: cx, cy, R; m, rover frame) to ground-relative
    heights ``dz`` (m) at rover-frame ``x, y`` (m).

    ``sigma`` is each point's height noise (m), ``bound`` marks free-space samples (upper bounds on the terrain),
    ``radius_bounds`` (K, 2) or (2,) the allowed rim radius range per start (m): a fit ending outside it is
    flagged ``at_bound``; ``tree`` an optional KD-tree over (x, y) reused across calls. The support is re-selected
    around the solution (``support_rounds``). A start gives None when too few points support it, when its centre
    runs away (farther than 2 R + 2 m from the start), or when it leaves its reach (``runaway_factor``: it stops
    there and takes no further round).
    """
    inits = np.asarray(inits, float).reshape(-1, 3)
    bounds = np.broadcast_to(np.asarray(radius_bounds, float), (len(inits), 2))
    if not len(inits) or not len(x):
        return [None] * len(inits)
    tree = tree if tree is not None else cKDTree(np.column_stack([x, y]))
    inv_sigma = 1.0 / np.asarray(sigma, float)
    r0 = np.clip(inits[:, 2], bounds[:, 0], bounds[:, 1])
    theta = np.column_stack([inits[:, 0], inits[:, 1], r0, np.zeros(len(inits)), np.zeros(len(inits))])
    f = config.runaway_factor
    reach = _Reach(f * bounds[:, 1], inits[:, :2], f * (2.0 * r0 + 2.0))
    live = np.arange(len(inits))
    for round_ in range(config.support_rounds):
        b = _gather(tree, x, y, dz, inv_sigma, bound, theta[live], config)
        if round_ == 0:
            theta[live, 3] = np.maximum(0.1, -_masked_quantile(b.dz, b.mask, 0.05, -0.1))
        theta[live], e, normal = _solve(theta[live], b, config, reach.take(live))
        if round_ + 1 < config.support_rounds:
            live = live[reach.take(live).holds(theta[live])]
    out: list[RimFit | None] = [None] * len(inits)
    for k, fit in zip(live, _summarise(theta[live], e, normal, b, inits[live], r0[live], bounds[live], config)):
        out[k] = fit
    return out


def _summarise(theta: np.ndarray, e: np.ndarray, normal: np.ndarray, b: _Batch, inits: np.ndarray, r0: np.ndarray,
               bounds: np.ndarray, config: RimFitConfig) -> list[RimFit | None]:
    """``RimFit`` of each solution ``theta`` (K, 5) with its residuals ``e``, normal matrix and support ``b``
    (score, uncertainty, support counts, bound flag), or None for too little support or a runaway centre."""
    n = b.mask.sum(axis=1)
    real = b.mask & ~b.bound
    ground = _masked_quantile(b.dz, real, 0.5, 0.0)
    flat = np.column_stack([theta[:, :3], np.zeros(len(theta)), ground])
    score = _soft_l1(_residuals(flat, b, config.rim_ratio), config.loss_scale) - _soft_l1(e, config.loss_scale)
    mse = np.sum(e ** 2, axis=1) / np.maximum(n, 1)
    r_centre = np.hypot(b.x - theta[:, 0:1], b.y - theta[:, 1:2])
    inside = (r_centre < theta[:, 2:3]) & real
    core = (r_centre < 0.5 * theta[:, 2:3]) & b.mask
    out: list[RimFit | None] = []
    for k in range(len(theta)):
        cx, cy, radius, depth, z0 = theta[k]
        if n[k] < config.min_points or np.hypot(cx - inits[k, 0], cy - inits[k, 1]) > 2.0 * r0[k] + 2.0:
            out.append(None)
            continue
        try:
            cov = np.linalg.inv(normal[k]) * max(1.0, float(mse[k]))
            var_xy, var_r = 0.5 * (cov[0, 0] + cov[1, 1]), cov[2, 2]
        except np.linalg.LinAlgError:
            var_xy = var_r = radius ** 2
        floor = config.sigma_floor_m + config.sigma_floor_frac * radius
        out.append(RimFit(cx=float(cx), cy=float(cy), radius=float(radius * config.radius_scale), depth=float(depth),
                          z0=float(z0), score=float(score[k]), sigma_xy=float(np.hypot(np.sqrt(max(var_xy, 0.0)), floor)),
                          sigma_radius=float(np.hypot(np.sqrt(max(var_r, 0.0)), floor)),
                          n_inside=int(inside[k].sum()), n_core=int(core[k].sum()), n_points=int(n[k]),
                          at_bound=bool(not bounds[k, 0] <= radius <= bounds[k, 1])))
    return out


def fit_crater(x: np.ndarray, y: np.ndarray, dz: np.ndarray, sigma: np.ndarray, bound: np.ndarray,
               init: tuple[float, float, float], radius_bounds: tuple[float, float],
               config: RimFitConfig = RimFitConfig(), tree: cKDTree | None = None) -> RimFit | None:
    """``fit_craters`` for one start ``init`` = (cx, cy, R) (m, rover frame) and ``radius_bounds`` (m)."""
    return fit_craters(x, y, dz, sigma, bound, np.asarray([init], float), np.asarray(radius_bounds, float),
                       config, tree)[0]
