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
