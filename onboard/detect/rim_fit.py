"""Fit a parametric simple-crater height model to the points around a candidate.

Model (heights relative to the local ground model, ``r`` = distance from the centre, ``R`` = rim radius,
``h`` = rim-to-floor depth, ``k`` = rim height / depth):
    inside  (r < R): z0 - (1 - k) h + h (r / R)^2          (paraboloid bowl rising to the rim crest)
    outside (r >= R): z0 + k h (R / r)^3                   (ejecta blanket decaying with distance)
The fit uses every point near the candidate, ground and rim included, so it works from partial arcs, from
the far wall alone (near rim occluded or outside the field of view) and when the crater fills the view.
Points are weighted by their height noise and a soft-L1 loss limits the pull of boulders and outliers.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial import cKDTree


@dataclass(frozen=True)
class RimFitConfig:
    """Parameters of the crater model fit.

    rim_ratio: rim height as a fraction of the rim-to-floor depth (fresh simple craters: ~0.2).
    support_factor: points within support_factor * R (+ support_margin_m) of the centre enter the fit.
    loss_scale: soft-L1 scale in units of each point's noise sigma.
    max_nfev: iteration cap of the least-squares solver; tol: its relative cost/step tolerance.
    irls_iterations: re-weighting rounds of the robust (soft-L1) fit.
    max_points: larger supports are thinned by a regular stride to this many points (speed).
    sigma_floor_m / sigma_floor_frac: floor on the reported 1-sigma centre error (model mismatch), metres
        plus a fraction of the radius.
    """

    rim_ratio: float = 0.2
    support_factor: float = 1.8
    support_margin_m: float = 1.0
    loss_scale: float = 3.0
    max_nfev: int = 40
    tol: float = 1e-5
    irls_iterations: int = 2
    max_points: int = 300
    sigma_floor_m: float = 0.3
    sigma_floor_frac: float = 0.05


@dataclass(frozen=True)
class RimFit:
    """One fitted crater: centre (m, rover frame), rim radius R (m), rim-to-floor depth (m), ground offset z0 (m),
    fit score (soft-L1 cost of the flat-ground model minus that of the crater model), 1-sigma centre and radius
    errors (m), the number of points that lie inside the fitted rim, and whether the radius ended on one of its
    bounds (the crater is then not of the size searched for)."""

    cx: float
    cy: float
    radius: float
    depth: float
    z0: float
    score: float
    sigma_xy: float
    sigma_radius: float
    n_inside: int
    n_points: int
    at_bound: bool


def crater_profile(r: np.ndarray, radius: float, depth: float, rim_ratio: float) -> np.ndarray:
    """Model height (m) relative to the ground at distance ``r`` (m) from the centre of a crater."""
    rr = np.asarray(r, float) / radius
    ro = 1.0 / np.maximum(rr, 1.0)
    return np.where(rr < 1.0, depth * (rr * rr - (1.0 - rim_ratio)), rim_ratio * depth * ro * ro * ro)


def _residuals(theta: np.ndarray, x: np.ndarray, y: np.ndarray, dz: np.ndarray, inv_sigma: np.ndarray,
               bound: np.ndarray, rim_ratio: float) -> np.ndarray:
    """Normalised height residuals; ``bound`` entries are upper bounds (free space) and only count when violated."""
    cx, cy, radius, depth, z0 = theta
    r = np.hypot(x - cx, y - cy)
    e = (dz - z0 - crater_profile(r, radius, depth, rim_ratio)) * inv_sigma
    return np.where(bound, np.minimum(e, 0.0), e)


def _jacobian(theta: np.ndarray, x: np.ndarray, y: np.ndarray, dz: np.ndarray, inv_sigma: np.ndarray,
              bound: np.ndarray, rim_ratio: float) -> np.ndarray:
    cx, cy, radius, depth, _ = theta
    ux, uy = x - cx, y - cy
    r = np.maximum(np.hypot(ux, uy), 1e-9)
    rr = r / radius
    inside = rr < 1.0
    ro = np.maximum(rr, 1.0)
    # d f / d(cx, cy): inside f = h (r/R)^2 + c, outside f = k h (R/r)^3
    dr_in = 2.0 * depth * r / radius ** 2
    dr_out = -3.0 * rim_ratio * depth * ro ** -3 / r
    df_dr = np.where(inside, dr_in, dr_out)
    jac = np.empty((len(x), 5))
    jac[:, 0] = -df_dr * ux / r
    jac[:, 1] = -df_dr * uy / r
    jac[:, 2] = np.where(inside, -2.0 * depth * rr ** 2 / radius, 3.0 * rim_ratio * depth * ro ** -3 / radius)
    jac[:, 3] = np.where(inside, rr ** 2 - (1.0 - rim_ratio), rim_ratio * ro ** -3)
    jac[:, 4] = 1.0
    active = ~bound | (_residuals(theta, x, y, dz, inv_sigma, bound, rim_ratio) < 0.0)
    return -jac * (inv_sigma * active)[:, None]


def _soft_l1(e: np.ndarray, scale: float) -> float:
    """Total soft-L1 cost of normalised residuals ``e`` (matching scipy's definition)."""
    s = (e / scale) ** 2
    return float(scale ** 2 * np.sum(2.0 * (np.sqrt(1.0 + s) - 1.0)) / 2.0)


def _support(tree: cKDTree, cx: float, cy: float, radius: float, config: RimFitConfig) -> np.ndarray:
    """Indices of the points entering a fit around (cx, cy), thinned to ``max_points`` by a regular stride."""
    idx = np.sort(np.asarray(tree.query_ball_point((cx, cy), config.support_factor * radius + config.support_margin_m),
                             dtype=np.int64))
    return idx[::max(1, int(np.ceil(len(idx) / config.max_points)))]


def _solve(xs: np.ndarray, ys: np.ndarray, dzs: np.ndarray, inv_s: np.ndarray, bound: np.ndarray,
           theta0: np.ndarray, config: RimFitConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Robust least squares of the crater model from ``theta0`` = (cx, cy, R, depth, z0).

    Soft-L1 robustness by iteratively re-weighted Levenberg-Marquardt (MINPACK, much cheaper per iteration than
    the bounded trust-region solver); bounds are checked by the caller. Returns (theta, normalised residuals,
    weighted Jacobian).
    """
    theta = theta0.copy()
    args = (xs, ys, dzs, inv_s, bound, config.rim_ratio)
    for _ in range(config.irls_iterations):
        e = _residuals(theta, *args)
        sw = (1.0 + (e / config.loss_scale) ** 2) ** -0.25    # sqrt of the soft-L1 IRLS weight
        sol = least_squares(lambda t: _residuals(t, *args) * sw, theta, jac=lambda t: _jacobian(t, *args) * sw[:, None],
                            method="lm", max_nfev=config.max_nfev, ftol=config.tol, xtol=config.tol)
        theta = sol.x
        theta[2], theta[3] = abs(theta[2]), abs(theta[3])
    return theta, _residuals(theta, *args), sol.jac


def fit_crater(x: np.ndarray, y: np.ndarray, dz: np.ndarray, sigma: np.ndarray, bound: np.ndarray,
               init: tuple[float, float, float], radius_bounds: tuple[float, float],
               config: RimFitConfig = RimFitConfig(), tree: cKDTree | None = None) -> RimFit | None:
    """Fit the crater model to ground-relative heights ``dz`` (m) at rover-frame ``x, y`` (m).

    ``sigma`` is each point's height noise (m), ``bound`` marks free-space samples (upper bounds on the terrain),
    ``init`` = (cx, cy, R) the starting centre and radius (m), ``radius_bounds`` the allowed rim radius range (m):
    a fit ending outside it is flagged ``at_bound``; ``tree`` an optional KD-tree over (x, y) reused across fits.
    The support is re-selected around the first solution and the fit repeated once. Returns None when too few
    points support the fit or the centre runs away from the start.
    """
    lo_r, hi_r = radius_bounds
    tree = tree if tree is not None else cKDTree(np.column_stack([x, y]))
    cx0, cy0, r0 = init
    r0 = float(np.clip(r0, lo_r, hi_r))
    theta = np.array([cx0, cy0, r0, np.nan, 0.0])
    for _ in range(2):
        idx = _support(tree, theta[0], theta[1], theta[2], config)
        if len(idx) < 12:
            return None
        xs, ys, dzs, inv_s, bs = x[idx], y[idx], dz[idx], 1.0 / sigma[idx], bound[idx]
        if not np.isfinite(theta[3]):
            theta[3] = max(0.1, float(-np.percentile(dzs, 5)))
        new, e, jac = _solve(xs, ys, dzs, inv_s, bs, theta, config)
        settled = np.hypot(*(new[:2] - theta[:2])) < 0.1 * new[2] and abs(new[2] - theta[2]) < 0.1 * new[2]
        theta = new
        if settled or not lo_r * 0.5 < theta[2] < 2.0 * hi_r:
            break
    cx, cy, radius, depth, z0 = theta
    if np.hypot(cx - cx0, cy - cy0) > 2.0 * r0 + 2.0:
        return None
    flat = _residuals(np.array([cx, cy, radius, 0.0, float(np.median(dzs[~bs])) if (~bs).any() else 0.0]),
                      xs, ys, dzs, inv_s, bs, config.rim_ratio)
    score = _soft_l1(flat, config.loss_scale) - _soft_l1(e, config.loss_scale)
    n = len(dzs)
    try:
        cov = np.linalg.inv(jac.T @ jac) * max(1.0, float(np.mean(e ** 2)))
        var_xy, var_r = 0.5 * (cov[0, 0] + cov[1, 1]), cov[2, 2]
    except np.linalg.LinAlgError:
        var_xy = var_r = radius ** 2
    floor = config.sigma_floor_m + config.sigma_floor_frac * radius
    inside = (np.hypot(xs - cx, ys - cy) < radius) & ~bs
    return RimFit(cx=float(cx), cy=float(cy), radius=float(radius), depth=float(depth), z0=float(z0),
                  score=score, sigma_xy=float(np.hypot(np.sqrt(max(var_xy, 0.0)), floor)),
                  sigma_radius=float(np.hypot(np.sqrt(max(var_r, 0.0)), floor)),
                  n_inside=int(inside.sum()), n_points=n, at_bound=bool(not lo_r <= radius <= hi_r))
