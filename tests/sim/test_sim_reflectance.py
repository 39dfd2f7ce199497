"""Photometry: Hapke against the formula at known geometries, Lambert laws, rendered planes."""
from __future__ import annotations

import math

import numpy as np
import pytest

from sim.reflectance import HapkeParams, hapke, lambert, lunar_lambert
from sim.render import level_ground, render_ortho


def _hapke_smooth_reference(i_deg, e_deg, g_deg, w, b, c, b0, h):
    """Hapke smooth-surface I/F written out independently for scalars (Hapke 2002 H, 2-lobe HG, SHOE)."""
    mu0, mu = math.cos(math.radians(i_deg)), math.cos(math.radians(e_deg))
    g = math.radians(g_deg)
    gamma = math.sqrt(1 - w)
    r0 = (1 - gamma) / (1 + gamma)

    def big_h(x):
        return 1 / (1 - w * x * (r0 + (1 - 2 * r0 * x) / 2 * math.log((1 + x) / x)))

    p = (1 + c) / 2 * (1 - b * b) / (1 - 2 * b * math.cos(g) + b * b) ** 1.5 \
        + (1 - c) / 2 * (1 - b * b) / (1 + 2 * b * math.cos(g) + b * b) ** 1.5
    bg = b0 / (1 + math.tan(g / 2) / h)
    return math.pi * w / (4 * math.pi) * mu0 / (mu0 + mu) * ((1 + bg) * p + big_h(mu0) * big_h(mu) - 1)


GEOMETRIES = [(30.0, 0.0, 30.0), (60.0, 10.0, 55.0), (75.0, 20.0, 90.0), (10.0, 40.0, 48.0), (0.0, 0.0, 0.0)]


@pytest.mark.parametrize("i_deg, e_deg, g_deg", GEOMETRIES)
def test_hapke_matches_formula_without_roughness(i_deg, e_deg, g_deg):
    params = HapkeParams(theta_bar_deg=0.0)
    got = hapke(math.cos(math.radians(i_deg)), math.cos(math.radians(e_deg)), math.cos(math.radians(g_deg)), params)
    want = _hapke_smooth_reference(i_deg, e_deg, g_deg, params.w, params.b, params.c, params.b0, params.h)
    assert float(got) == pytest.approx(want, rel=1e-6)


def test_hapke_roughness_behaviour():
    rough, smooth = HapkeParams(), HapkeParams(theta_bar_deg=0.0)
    cos = np.cos(np.radians([30.0, 80.0]))
    # at nadir view, roughness barely changes moderate incidence and darkens grazing incidence
    r_rough = hapke(cos, 1.0, cos, rough)
    r_smooth = hapke(cos, 1.0, cos, smooth)
    assert r_rough[0] == pytest.approx(r_smooth[0], rel=0.15)
    assert r_rough[1] < r_smooth[1]
    assert hapke(-0.1, 1.0, 0.0, rough) == 0.0 and hapke(0.5, -0.1, 0.0, rough) == 0.0
    # lunar I/F at i = 30 deg, nadir view is of order 0.1
    assert 0.05 < float(r_rough[0]) < 0.2


def test_lambert_and_lunar_lambert():
    mu0 = np.array([1.0, 0.5, -0.2])
    np.testing.assert_allclose(lambert(mu0, 1.0, 0.5, albedo=0.3), [0.3, 0.15, 0.0])
    # at zero phase L = 1: pure Lommel-Seeliger 2 mu0 / (mu0 + mu)
    assert lunar_lambert(0.6, 0.6, 1.0, albedo=0.1) == pytest.approx(0.1)
    # at phase 90 deg, L(90) from McEwen's polynomial
    l90 = 1 - 0.019 * 90 + 2.42e-4 * 90 ** 2 - 1.46e-6 * 90 ** 3
    want = 0.1 * (2 * l90 * 0.5 / 1.5 + (1 - l90) * 0.5)
    assert lunar_lambert(0.5, 1.0, 0.0, albedo=0.1) == pytest.approx(want)


@pytest.mark.parametrize("model", ["hapke", "lambert", "lunar_lambert"])
def test_render_of_tilted_plane_matches_model(model):
    res = 0.5
    slope = np.radians(20.0)
    x = np.arange(64) * res
    height = np.tile(np.tan(slope) * x, (64, 1)).astype(np.float32)       # rises to the east
    sun_az, sun_inc = 270.0, 40.0                                          # sun in the west
    out = render_ortho(height, res, sun_az, sun_inc, model=model, shadows=False, fill=0.0)
    normal = np.array([-np.sin(slope), 0.0, np.cos(slope)])
    sun = np.array([-np.sin(np.radians(sun_inc)), 0.0, np.cos(np.radians(sun_inc))])
    from sim.reflectance import reflectance

    want = reflectance(model, normal @ sun, normal[2], sun[2])
    assert float(np.median(out[8:-8, 8:-8])) == pytest.approx(float(want), rel=1e-4)
    # fill light adds a constant fraction of the level-ground I/F
    filled = render_ortho(height, res, sun_az, sun_inc, model=model, shadows=False, fill=0.03)
    assert float(np.median(filled - out)) == pytest.approx(0.03 * level_ground(model, sun_inc), rel=1e-3)


def test_bad_photometric_parameters():
    with pytest.raises(ValueError, match="w"):
        HapkeParams(w=1.5)
    with pytest.raises(ValueError, match="model"):
        render_ortho(np.zeros((8, 8), np.float32), 1.0, 0.0, 30.0, model="phong")
