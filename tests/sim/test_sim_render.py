"""Cast shadows and ortho rendering."""
from __future__ import annotations

import numpy as np
import pytest

from sim.render import cast_shadows, render_ortho, sun_vector
from sim.terrain import add_crater, make_terrain


def _step(res):
    """A 2 m high wall along x = 0 (north-south), ground level elsewhere; 0.25 m pixels."""
    h = np.zeros((200, 200), np.float32)
    h[:, 95:100] = 2.0
    return h


def test_shadow_length_behind_a_wall():
    res = 0.25
    lit = cast_shadows(_step(res), res, sun_azimuth_deg=270.0, sun_incidence_deg=70.0)  # sun in the west
    row = lit[100]
    shadow = np.flatnonzero(row[100:] < 0.5)
    expected_px = 2.0 * np.tan(np.radians(70.0)) / res
    assert shadow.size == pytest.approx(expected_px, abs=2)
    assert row[:95].min() > 0.99                  # sunward side fully lit


@pytest.mark.parametrize("azimuth", [0.0, 45.0, 135.0, 200.0, 315.0])
def test_shadow_falls_away_from_the_sun(azimuth):
    h = np.zeros((201, 201), np.float32)
    h[95:106, 95:106] = 3.0
    lit = cast_shadows(h, 0.2, azimuth, 75.0)
    rows, cols = np.nonzero(lit < 0.5)
    # mean shadow offset (map x east, y north) points away from the sun
    dx, dy = cols.mean() - 100, -(rows.mean() - 100)
    sun = sun_vector(azimuth, 75.0)
    assert dx * sun[0] + dy * sun[1] < -1.0


def test_crater_shadows_at_high_incidence_none_at_zero(flat_config):
    terrain = make_terrain(flat_config(size_m=60.0, res_m=0.2), seed=0)
    add_crater(terrain, 0.0, 0.0, 20.0, 0.0)
    high = cast_shadows(terrain.height, terrain.res_m, 90.0, 80.0)
    zero = cast_shadows(terrain.height, terrain.res_m, 90.0, 0.0)
    assert (high < 0.5).mean() > 0.02
    assert zero.min() == 1.0
    img = render_ortho(terrain.height, terrain.res_m, 90.0, 80.0)
    # the shadow is inside the crater on its sunward (east) side
    col, row = terrain.map_to_pixel(np.array([6.0, -6.0]), np.array([0.0, 0.0]))
    assert img[int(row[0]), int(col[0])] < 0.2 * img[int(row[1]), int(col[1])]


def test_render_range_and_sun_checks(small_terrain):
    img = render_ortho(small_terrain.height, small_terrain.res_m, 135.0, 60.0, albedo=small_terrain.albedo)
    assert img.dtype == np.float32 and img.shape == small_terrain.height.shape
    assert 0.0 <= img.min() and img.max() <= 1.0 and img.mean() > 0.03
    for bad in (90.0, -1.0, 120.0):
        with pytest.raises(ValueError, match="sun_incidence_deg"):
            render_ortho(small_terrain.height, small_terrain.res_m, 0.0, bad)
