"""Patch sampling keeps image and crater coordinates aligned through crop, scale, flip and rotation."""
from __future__ import annotations

import numpy as np

from catalog.detect.cnn.model import ModelConfig
from catalog.detect.cnn.sampler import PatchSampler, SamplerConfig
from catalog.detect.cnn.sources import Source
from catalog.detect.cnn.targets import render_targets


def _dot_source() -> Source:
    """A dark image with one bright 9-px disc; its 'crater' sits exactly on it."""
    image = np.zeros((300, 300), np.float32)
    yy, xx = np.mgrid[:300, :300]
    centre = (141.0, 157.0)
    image[(xx - centre[0]) ** 2 + (yy - centre[1]) ** 2 <= 4.5 ** 2] = 1.0
    return Source(name="dot", image=image, craters=np.array([[*centre, 9.0]], np.float32), kind="sim")


def test_crater_coordinates_follow_the_image() -> None:
    config = SamplerConfig(patch_px=64, scale_min=0.8, scale_max=2.0, small_scale_max=1.5, noise_max=0.0,
                           blur_probability=0.0)
    sampler = PatchSampler([_dot_source()], ModelConfig(), config, seed=3)
    checked = 0
    for _ in range(200):
        patch, craters, ignored = sampler.sample()
        assert patch.shape == (64, 64) and patch.dtype == np.float32 and ignored.shape == (0, 3)
        if len(craters) != 1 or not (8 <= craters[0, 0] <= 55 and 8 <= craters[0, 1] <= 55):
            continue
        col, row, diameter = craters[0]
        bright = patch > patch.min() + 0.5 * (patch.max() - patch.min())
        rows, cols = np.nonzero(bright)
        assert abs(cols.mean() - col) < 0.6 and abs(rows.mean() - row) < 0.6
        assert abs(2.0 * np.sqrt(bright.sum() / np.pi) - diameter) < 0.2 * diameter + 1.0
        checked += 1
    assert checked >= 10


def test_batch_shapes_and_seed_determinism() -> None:
    make = lambda: PatchSampler([_dot_source()], ModelConfig(), SamplerConfig(patch_px=64), seed=7)  # noqa: E731
    a, b = make().batch(3), make().batch(3)
    grid = 64 // ModelConfig().stride
    assert a["image"].shape == (3, 1, 64, 64) and a["regression"].shape == (3, 3, grid, grid)
    assert all(a[k].shape[-2:] == (grid, grid) for k in ("heat", "heat_weight", "regression_weight"))
    for key in a:
        assert np.array_equal(a[key].numpy(), b[key].numpy())


def test_dont_care_discs_zero_the_weight_within_a_quarter_diameter() -> None:
    """An ignored 40 px circle and a 5 px crater (below the trained 6 px) become don't-care discs of D / 4 (at
    least one cell); a trained-size crater inside the ignored disc keeps its own peak weighted."""
    model = ModelConfig()
    ignored = np.array([[30.5, 20.5, 40.0]], np.float32)  # grid point (15, 10), radius 40 / 8 = 5 cells
    craters = np.array([[100.5, 100.5, 5.0], [34.5, 20.5, 10.0]], np.float32)  # grid (50, 50), (17, 10)
    t = render_targets(craters, 128, model, ignored=ignored)
    rows, cols = np.mgrid[:64, :64]
    in_ignored = (cols - 15) ** 2 + (rows - 10) ** 2 <= 25
    in_small = (cols - 50) ** 2 + (rows - 50) ** 2 <= 1
    expected = np.where(in_ignored | in_small, 0.0, 1.0)
    expected[t.heat > 0] = 1.0
    assert np.array_equal(t.heat_weight, expected)
    assert t.heat[10, 17] == 1.0 and t.heat_weight[10, 17] == 1.0 and t.heat_weight[10, 12] == 0.0
