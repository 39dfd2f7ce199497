"""The bench's ortho registration scoring (pipelines.bench.ortho) on synthetic images with known shifts."""
from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter, shift

from pipelines.bench.ortho import ScoringConfig, blur_by_tile, ortho_registration, registration_offsets


def _texture(seed: int, shape=(256, 384)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return gaussian_filter(rng.standard_normal(shape), 1.0)


def test_registration_offsets_recovers_a_known_shift_and_tile_centres():
    ref = _texture(0)
    image = shift(ref, (-0.5, 1.25), order=3, mode="reflect")  # content moved 1.25 px east, 0.5 px north
    shifts = registration_offsets(image, ref, tile_px=64)
    assert len(shifts.offsets) == 4 * 6 and len(shifts.rejected) == 0
    assert np.allclose(np.median(shifts.offsets, axis=0), (1.25, -0.5), atol=0.35)
    assert np.allclose(shifts.centres[0], (32, 32)) and np.allclose(shifts.centres[-1], (224, 352))
    # band-limited: no whole-pixel bias; OpenCV's plain estimator (sigma 0) is pulled towards whole pixels
    limited = registration_offsets(image, ref, tile_px=64, sigma_px=1.5)
    assert np.allclose(np.median(limited.offsets, axis=0), (1.25, -0.5), atol=0.03)
    assert abs(np.median(shifts.offsets[:, 1]) + 0.5) > 3 * abs(np.median(limited.offsets[:, 1]) + 0.5)


def test_blur_by_tile_blurs_only_its_tiles_and_keeps_nan():
    img = _texture(1, (128, 128))
    img[:5, :5] = np.nan
    out = blur_by_tile(img, np.array([[0.0, 2.0], [0.0, 0.0]]), 64)
    assert np.isnan(out[:5, :5]).all() and np.isfinite(out[5:]).all()
    assert np.array_equal(out[64:], img[64:]) and np.array_equal(out[5:64, 5:64], img[5:64, 5:64])
    assert out[:64, 64:].std() < 0.8 * img[:64, 64:].std()


def test_matched_scoring_of_a_perfect_but_coarse_mosaic_is_near_zero():
    # a perfectly registered mosaic whose right half came from a 4x coarser frame (sigma 3 px blur)
    ref = _texture(2, (256, 512))
    ortho = ref.copy()
    ortho[:, 256:] = gaussian_filter(ref, 3.0)[:, 256:]
    gsd = np.full((4, 8), 0.2)
    gsd[:, 4:] = 0.2 * 3.0 / 0.7
    scores, shifts = ortho_registration(ortho, ref, gsd, 0.2, ScoringConfig(), seed=0)
    assert scores["ortho_matched_rms_m"] < 0.05 and scores["ortho_matched_tiles_rejected"] == 0
    assert scores["ortho_floor_matched_rms_m"] < 0.05
    assert set(shifts) == {"matched", "full_band", "floor_matched", "floor_full_band"}
