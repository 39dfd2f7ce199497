"""Descent frames: the published camera poses project the truth onto the rendered image."""
from __future__ import annotations

import numpy as np
import pytest

from sim.descent import DescentConfig, DescentRenderer, descent_trajectory
from sim.terrain import add_crater, make_terrain


def test_projected_crater_lands_on_its_shadow(flat_config):
    terrain = make_terrain(flat_config(size_m=200.0, res_m=0.25), seed=0)
    add_crater(terrain, 12.0, -8.0, 16.0, 0.0)
    config = DescentConfig(n_frames=2, altitude_start_m=150.0, altitude_end_m=100.0, width_px=384, height_px=384)
    frames = descent_trajectory(terrain, config, seed=3)
    renderer = DescentRenderer(terrain, sun_azimuth_deg=90.0, sun_incidence_deg=75.0, config=config)
    intr = config.intrinsics()
    K = np.array([[intr["fx"], 0, intr["cx"]], [0, intr["fy"], intr["cy"]], [0, 0, 1]])
    for k, frame in enumerate(frames):
        image = renderer.render(frame, seed=k).astype(float)
        def project(x, y):
            p = frame.R_world_to_cam @ (np.array([x, y, terrain.height_at(x, y)]) - frame.center_m)
            u, v, w = K @ p
            return int(round(v / w)), int(round(u / w))
        # sun in the east: the east inner wall is in shadow, the west inner wall is lit
        r_e, c_e = project(12.0 + 5.0, -8.0)
        r_w, c_w = project(12.0 - 5.0, -8.0)
        assert image[r_e - 1:r_e + 2, c_e - 1:c_e + 2].mean() < 0.25 * image[r_w - 1:r_w + 2, c_w - 1:c_w + 2].mean()
        assert np.median(image) > 40


def test_descent_start_altitude_fits_the_site():
    config = DescentConfig()
    assert config.start_altitude(1000.0) == 1000.0
    fit = config.start_altitude(600.0)
    assert 2 * fit * np.tan(np.radians(22.5)) == pytest.approx(0.85 * 600.0)
    with pytest.raises(ValueError, match="too small"):
        config.start_altitude(50.0)


def test_descent_is_deterministic(small_terrain):
    config = DescentConfig(n_frames=2, altitude_start_m=150.0, width_px=128, height_px=128)
    a = descent_trajectory(small_terrain, config, seed=5)
    b = descent_trajectory(small_terrain, config, seed=5)
    assert [f.to_json() for f in a] == [f.to_json() for f in b]
    renderer = DescentRenderer(small_terrain, 200.0, 50.0, config)
    np.testing.assert_array_equal(renderer.render(a[1], seed=9), renderer.render(b[1], seed=9))
    assert not np.array_equal(renderer.render(a[1], seed=9), renderer.render(a[1], seed=10))
