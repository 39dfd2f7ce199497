"""The vectorised crater-model fit: batch = one-by-one, accuracy on exact data, radius calibration, bad starts."""
from __future__ import annotations

import numpy as np

from onboard.detect.rim_fit import RimFitConfig, crater_profile, fit_crater, fit_craters

CONFIG = RimFitConfig(radius_scale=1.0)     # the raw model radius (no rounded-rim calibration)


def _surface(craters: list[tuple[float, float, float, float]], seed: int = 0, spacing: float = 0.25,
             noise: float = 0.02) -> tuple[np.ndarray, ...]:
    """Gridded points (x, y, dz) over a 40 m square holding model craters (cx, cy, R, depth), with height noise."""
    g = np.arange(-20.0, 20.0, spacing)
    x, y = (a.ravel() for a in np.meshgrid(g, g))
    dz = np.zeros_like(x)
    for cx, cy, radius, depth in craters:
        dz += crater_profile(np.hypot(x - cx, y - cy), radius, depth, CONFIG.rim_ratio)
    dz += np.random.default_rng(seed).normal(0.0, noise, len(x))
    return x, y, dz, np.full(len(x), 0.05), np.zeros(len(x), bool)


def test_batch_matches_single_fits_and_recovers_the_model():
    craters = [(-8.0, 5.0, 2.5, 0.8), (7.0, -6.0, 4.0, 1.3)]
    x, y, dz, sigma, bound = _surface(craters)
    inits = np.array([[-7.3, 5.6, 2.0], [7.8, -5.2, 5.0]])
    batch = fit_craters(x, y, dz, sigma, bound, inits, np.array([1.5, 10.0]), CONFIG)
    for (cx, cy, radius, depth), init, fit in zip(craters, inits, batch):
        single = fit_crater(x, y, dz, sigma, bound, tuple(init), (1.5, 10.0), CONFIG)
        assert fit is not None and single is not None
        assert np.allclose([fit.cx, fit.cy, fit.radius], [single.cx, single.cy, single.radius], atol=1e-3)
        assert np.hypot(fit.cx - cx, fit.cy - cy) < 0.05 and abs(fit.radius - radius) < 0.05
        assert abs(fit.depth - depth) < 0.05 and fit.score > 100 and not fit.at_bound


def test_radius_scale_multiplies_the_reported_radius():
    x, y, dz, sigma, bound = _surface([(0.0, 0.0, 3.0, 0.9)])
    raw = fit_crater(x, y, dz, sigma, bound, (0.3, 0.2, 2.5), (1.5, 10.0), CONFIG)
    scaled = fit_crater(x, y, dz, sigma, bound, (0.3, 0.2, 2.5), (1.5, 10.0), RimFitConfig(radius_scale=1.1))
    assert raw is not None and scaled is not None
    assert abs(scaled.radius - 1.1 * raw.radius) < 1e-6


def test_starts_without_support_give_none():
    x, y, dz, sigma, bound = _surface([(0.0, 0.0, 3.0, 0.9)])
    out = fit_craters(x, y, dz, sigma, bound, np.array([[100.0, 100.0, 3.0], [0.2, 0.1, 3.0]]),
                      np.array([1.5, 10.0]), CONFIG)
    assert out[0] is None and out[1] is not None
    assert fit_craters(x, y, dz, sigma, bound, np.zeros((0, 3)), np.array([1.5, 10.0]), CONFIG) == []


def test_linearisation_matches_finite_differences():
    """The fused residual / Jacobian pass: its normal matrix and gradient equal J^T W J and J^T W e of a numerical
    Jacobian of the residuals (points inside and outside the rim, satisfied and violated free-space bounds)."""
    from onboard.detect.rim_fit import _Batch, _linearise, _residuals

    rng = np.random.default_rng(3)
    k, p = 3, 80
    x, y = rng.uniform(-8, 8, (k, p)), rng.uniform(-8, 8, (k, p))
    dz, bound = rng.normal(0.0, 0.4, (k, p)), rng.random((k, p)) < 0.3
    batch = _Batch(x, y, dz, np.full((k, p), 20.0), bound, np.ones((k, p), bool), np.where(bound, 0.0, np.inf))
    theta = np.array([[0.3, -0.2, 3.0, 0.8, 0.05], [1.0, 1.0, 5.0, 1.2, -0.1], [-2.0, 0.5, 2.0, 0.4, 0.0]])
    lin = _linearise(theta, batch, CONFIG)
    e = _residuals(theta, batch, CONFIG.rim_ratio)
    assert np.allclose(lin.e, e)
    jac = np.zeros((k, p, 5))
    for i in range(5):
        h = np.zeros(5)
        h[i] = 1e-6
        jac[:, :, i] = (_residuals(theta + h, batch, CONFIG.rim_ratio)
                        - _residuals(theta - h, batch, CONFIG.rim_ratio)) / 2e-6
    w = 1.0 / np.sqrt(1.0 + (e / CONFIG.loss_scale) ** 2)
    prior = _linearise(theta, _Batch(*(a[:, :0] for a in (x, y, dz, dz, bound, bound, dz))), CONFIG)  # prior only
    normal = np.einsum("kp,kpi,kpj->kij", w, jac, jac) + prior.normal
    grad = np.einsum("kp,kpi,kp->ki", w, jac, e) + prior.grad
    assert np.allclose(lin.normal, normal, rtol=1e-4, atol=1e-3)
    assert np.allclose(lin.grad, grad, rtol=1e-4, atol=1e-3)


def test_masked_quantile_equals_numpy():
    from onboard.detect.rim_fit import _masked_quantile

    rng = np.random.default_rng(1)
    values, mask = rng.normal(size=(6, 40)), rng.random((6, 40)) < 0.6
    mask[4] = False
    mask[5] = False
    mask[5, 7] = True
    for q in (0.05, 0.5):
        got = _masked_quantile(values, mask, q, empty=-7.0)
        want = [np.quantile(v[m], q) if m.any() else -7.0 for v, m in zip(values, mask)]
        assert np.allclose(got, want, rtol=0, atol=1e-12)


def test_start_that_runs_out_of_reach_gives_none():
    """A start inside a 6 m crater that may only fit radii of 1.5-2 m: its radius grows past the bound. Without a
    reach limit it comes back flagged at_bound; with runaway_factor 1 it stops at the first step out and is None."""
    x, y, dz, sigma, bound = _surface([(0.0, 0.0, 6.0, 1.8)])
    args = (x, y, dz, sigma, bound, np.array([[0.5, 0.0, 1.8]]), np.array([1.5, 2.0]))
    free = fit_craters(*args, RimFitConfig(runaway_factor=1e9))[0]
    assert free is not None and free.at_bound and free.radius > 2.0
    assert fit_craters(*args, RimFitConfig(runaway_factor=1.0))[0] is None
