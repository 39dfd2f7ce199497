"""Shadow lengths measured in the image along the sun direction (catalog.detect.shadow_length)."""
from __future__ import annotations

import time

import cv2
import numpy as np
import pytest

from catalog.detect.measure import MeasureConfig, shadow_depths
from catalog.detect.shading import sun_direction_px
from catalog.detect.shadow_length import ShadowLengthConfig, measure_shadow_lengths


def _scene(circles: np.ndarray, lengths: np.ndarray, azimuth: float, shape=(300, 300), seed: int = 0,
           background: np.ndarray | None = None) -> np.ndarray:
    """Noisy flat image with craters whose sun-side wall is dark from the rim over ``lengths`` px."""
    rng = np.random.default_rng(seed)
    image = np.full(shape, 100.0) if background is None else background.copy()
    rows, cols = np.mgrid[0:shape[0], 0:shape[1]].astype(float)
    s = sun_direction_px(azimuth)
    for (col, row, diameter), length in zip(circles, lengths):
        r = diameter / 2.0
        inside = np.hypot(cols - col, rows - row) <= r
        towards_sun = (cols - col) * s[0] + (rows - row) * s[1]
        image[inside & (towards_sun > r - length)] *= 0.1
    return (image + rng.normal(0.0, 2.0, shape)).astype(np.float32)


@pytest.mark.parametrize("azimuth", [0.0, 90.0, 135.0, 250.0])
def test_lengths_recovered_for_any_azimuth(azimuth):
    circles = np.array([[80.0, 80.0, 40.0], [200.0, 90.0, 60.0], [100.0, 210.0, 24.0], [220.0, 220.0, 80.0]])
    lengths = np.array([10.0, 25.0, 6.0, 30.0])
    measured = measure_shadow_lengths(_scene(circles, lengths, azimuth), circles, azimuth)
    np.testing.assert_allclose(measured, lengths, atol=1.5)


def test_lengths_relative_to_local_surroundings():
    """A crater on a bright patch and one on a dark patch: the same relative shadow is found in both."""
    background = np.full((200, 300), 40.0)
    background[:, 150:] = 160.0
    circles = np.array([[70.0, 100.0, 50.0], [230.0, 100.0, 50.0]])
    lengths = np.array([15.0, 15.0])
    measured = measure_shadow_lengths(_scene(circles, lengths, 90.0, (200, 300), background=background), circles,
                                      90.0)
    np.testing.assert_allclose(measured, lengths, atol=1.5)


def test_unreliable_shadows_are_nan_and_absent_ones_zero():
    circles = np.array([[60.0, 60.0, 40.0],     # no shadow: 0
                        [160.0, 60.0, 40.0],    # shadow reaching the far rim
                        [240.0, 60.0, 6.0],     # crater too small
                        [60.0, 200.0, 40.0],    # dark run in the middle, not at the rim: 0
                        [5.0, 150.0, 40.0]])    # line leaves the image
    image = _scene(circles[[0, 1, 2, 4]], np.array([0.0, 40.0, 3.0, 10.0]), 90.0)
    image[195:206, 50:60] = 10.0  # a dark spot inside the fourth crater, away from its rim
    measured = measure_shadow_lengths(image, circles, 90.0)
    np.testing.assert_array_equal(measured[[0, 3]], [0.0, 0.0])
    assert np.isnan(measured[[1, 2, 4]]).all()
    legacy = measure_shadow_lengths(image, circles, 90.0, ShadowLengthConfig(zero_without_run=False))
    assert np.isnan(legacy).all()


def test_empty_and_bad_input():
    assert measure_shadow_lengths(np.zeros((20, 20)), np.zeros((0, 3)), 90.0).shape == (0,)
    with pytest.raises(ValueError, match="image"):
        measure_shadow_lengths(np.zeros((4, 20, 20)), np.array([[5.0, 5.0, 10.0]]), 90.0)


def test_paraboloid_depth_round_trip():
    """Lengths from a drawn cast shadow give back the bowl depth through measure.shadow_depths."""
    diameter, depth, incidence = 60.0, 12.0, 60.0
    tan_e = np.tan(np.radians(90.0 - incidence))
    length = diameter - tan_e * diameter ** 2 / (4.0 * depth)  # inverse of the cast-shadow formula
    circles = np.array([[150.0, 150.0, diameter]])
    measured = measure_shadow_lengths(_scene(circles, np.array([length]), 135.0), circles, 135.0)
    found = shadow_depths(circles[:, 2], measured, incidence, config=MeasureConfig(shadow_dimmed_walls=False))
    assert abs(found.depth_px[0] - depth) / depth < 0.1
    assert 0.0 < found.sigma_px[0] < 0.3 * depth  # the paraboloid model error dominates


def _rendered_paraboloid(diameter: float, depth: float, azimuth: float, incidence: float, size: int = 200
                         ) -> np.ndarray:
    """Lommel-Seeliger nadir image (no fill light, no noise) of a rimless paraboloid at the centre, with cast
    shadows marched towards the sun."""
    rows, cols = np.mgrid[0:size, 0:size].astype(np.float32)
    rho2 = ((cols - size / 2) ** 2 + (rows - size / 2) ** 2) / (diameter / 2) ** 2
    height = np.where(rho2 < 1.0, depth * (rho2 - 1.0), 0.0).astype(np.float32)
    grad_row, grad_col = np.gradient(height)
    s = sun_direction_px(azimuth)
    sun = np.array([np.sin(np.radians(incidence)) * s[0], np.sin(np.radians(incidence)) * s[1],
                    np.cos(np.radians(incidence))])
    norm = np.sqrt(grad_col ** 2 + grad_row ** 2 + 1.0)
    mu0 = np.clip((-grad_col * sun[0] - grad_row * sun[1] + sun[2]) / norm, 0.0, None)
    image = mu0 / (mu0 + 1.0 / norm)
    lit = np.ones_like(image, dtype=bool)
    tan_e = np.tan(np.radians(90.0 - incidence))
    for t in np.arange(0.5, diameter, 0.5):
        ahead = cv2.remap(height, cols + np.float32(t * s[0]), rows + np.float32(t * s[1]), cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_REPLICATE)
        lit &= ahead <= height + t * tan_e
    return np.where(lit, image, 0.0).astype(np.float32)


@pytest.mark.parametrize("incidence, d_ratio, cast_only_min", [(60.0, 0.1, 1.3), (60.0, 0.17, 1.05),
                                                               (80.0, 0.12, None)])
def test_rendered_paraboloid_depth(incidence, d_ratio, cast_only_min):
    """On a rendered bowl the dark run is the cast shadow plus the too-dim lit wall: the dimmed-wall model gives
    back the depth; the cast-shadow formula alone reads short runs far too deep (at 60 deg incidence a bowl of
    d/D 0.1 casts no shadow at all, yet its sun-side wall reads dark)."""
    diameter, azimuth = 60.0, 135.0
    circles = np.array([[100.0, 100.0, diameter]])
    image = _rendered_paraboloid(diameter, d_ratio * diameter, azimuth, incidence)
    length = measure_shadow_lengths(image, circles, azimuth)
    found = shadow_depths(circles[:, 2], length, incidence).depth_px[0]
    assert found == pytest.approx(d_ratio * diameter, rel=0.08)
    cast_only = shadow_depths(circles[:, 2], length, incidence, config=MeasureConfig(shadow_dimmed_walls=False))
    if cast_only_min is not None:
        assert cast_only.depth_px[0] > cast_only_min * d_ratio * diameter


def test_fast_for_a_thousand_craters():
    rng = np.random.default_rng(1)
    image = rng.uniform(50.0, 150.0, (2000, 2000)).astype(np.float32)
    circles = np.c_[rng.uniform(0, 2000, (1000, 2)), rng.uniform(8.0, 200.0, 1000)]
    measure_shadow_lengths(image, circles, 135.0)  # warm-up
    start = time.perf_counter()
    measure_shadow_lengths(image, circles, 135.0)
    assert time.perf_counter() - start < 0.5  # target 0.2 s; slack for the shared CPU
