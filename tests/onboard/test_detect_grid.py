"""Grid helpers of the detector's fast path: OpenCV smoothing = scipy's Gaussian filter, the closed-form plane solve
= numpy's, and the thinning's first point per cell = np.unique's."""
from __future__ import annotations

import numpy as np
from scipy import ndimage

from onboard.detect.cloud import first_per_cell
from onboard.detect.ground import _plane_offset
from onboard.detect.smoothing import gaussian_smooth


def test_gaussian_smooth_equals_scipy_constant_mode():
    rng = np.random.default_rng(0)
    grid = rng.random((60, 45))
    for sigma, truncate in ((1.5, 4.0), (24.0, 4.0), (3.0, 3.0)):   # kernel wider than the grid included
        want = ndimage.gaussian_filter(grid, sigma, mode="constant", cval=0.0, truncate=truncate)
        assert np.allclose(gaussian_smooth(grid, sigma, truncate), want, rtol=0, atol=1e-12)
    stack = rng.random((30, 20, 9))
    got = gaussian_smooth(stack, 2.5)
    assert got.shape == stack.shape
    for c in range(9):
        assert np.allclose(got[..., c], ndimage.gaussian_filter(stack[..., c], 2.5, mode="constant"), atol=1e-12)
    assert gaussian_smooth(stack.astype(np.float32), 2.5).dtype == np.float32


def test_plane_offset_equals_linear_solve():
    rng = np.random.default_rng(2)
    m = rng.normal(size=(50, 3, 6))
    a = m @ np.swapaxes(m, 1, 2) + 0.5 * np.eye(3)
    b = rng.normal(size=(50, 3))
    got = _plane_offset(a[:, 0, 0], a[:, 0, 1], a[:, 0, 2], a[:, 1, 1], a[:, 1, 2], a[:, 2, 2], *b.T)
    want = np.linalg.solve(a + 1e-9 * np.eye(3), b[..., None])[:, 0, 0]
    assert np.allclose(got, want, rtol=1e-9, atol=1e-12)


def test_first_per_cell_equals_unique_first_index():
    rng = np.random.default_rng(4)
    cell = rng.integers(-40, 40, size=(5000, 3))
    want = np.sort(np.unique(cell[:, 0] * 1_000_003 + cell[:, 1] * 1009 + cell[:, 2], return_index=True)[1])
    assert np.array_equal(first_per_cell(cell), want)
    assert len(first_per_cell(np.zeros((0, 3), dtype=np.int64))) == 0
