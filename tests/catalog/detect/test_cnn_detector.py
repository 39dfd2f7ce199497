"""CnnDetector: the weights-missing error, input checks, and (committed weights) a rendered crater."""
from __future__ import annotations

import numpy as np
import pytest

from catalog.detect.cnn import COLUMNS, DEFAULT_WEIGHTS, CnnDetector

needs_weights = pytest.mark.skipif(not DEFAULT_WEIGHTS.is_file(), reason="no committed weights (run `make train`)")


def test_missing_weights_names_the_path_and_make_train(tmp_path) -> None:
    missing = tmp_path / "nothing.pt"
    with pytest.raises(FileNotFoundError, match=r"nothing\.pt.*make train"):
        CnnDetector(weights=missing)


def _bowl_scene(craters: list[tuple[float, float, float]], size: int = 512, res_m: float = 0.5) -> np.ndarray:
    """NAC-like rendering of parabolic bowls (col, row, D px; depth D/5, raised rim) on gently rough ground."""
    from sim.render import render_ortho

    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[:size, :size].astype(np.float32)
    height = rng.normal(0.0, 0.02, (size, size)).astype(np.float32)
    for col, row, d in craters:
        rho = np.hypot(xx - col, yy - row) / (d / 2.0)
        depth = 0.2 * d * res_m
        bowl = np.where(rho < 1.0, depth * (rho ** 2 - 1.0), 0.08 * depth * np.exp(-((rho - 1.0) / 0.25) ** 2))
        height += bowl.astype(np.float32)
    radiance = render_ortho(height, res_m, sun_azimuth_deg=270.0, sun_incidence_deg=60.0)
    return (np.clip(radiance / radiance.max(), 0, 1) * 255).astype(np.uint8)


@needs_weights
def test_rendered_craters_are_found_at_the_right_place_and_size() -> None:
    truth = np.array([(120.0, 140.0, 14.0), (300.0, 330.0, 30.0), (380.0, 140.0, 90.0)])
    det = CnnDetector(weights=DEFAULT_WEIGHTS, threads=2).detect(_bowl_scene([tuple(t) for t in truth]), 0.5)
    assert list(det.columns) == list(COLUMNS)
    assert det["confidence"].between(0.0, 1.0).all()
    xy = det[["image_col_px", "image_row_px"]].to_numpy()
    for col, row, d in truth:
        offset = np.hypot(xy[:, 0] - col, xy[:, 1] - row)
        best = int(np.argmin(offset))
        assert offset[best] <= 0.25 * d, (col, row, d, det.iloc[best].to_dict())
        assert abs(det["image_diameter_px"].iloc[best] - d) <= 0.25 * d


@needs_weights
def test_bad_input_and_empty_images() -> None:
    detector = CnnDetector(weights=DEFAULT_WEIGHTS)
    with pytest.raises(ValueError, match="^resolution_m"):
        detector.detect(np.zeros((64, 64), np.uint8), resolution_m=0.0)
    with pytest.raises(ValueError, match="^image"):
        detector.detect(np.zeros((4, 64, 64)), resolution_m=0.5)
    assert detector.detect(np.full((64, 64), np.nan, np.float32), 0.5).empty
    flat = detector.detect(np.full((100, 90), 7, np.uint16), 0.5)
    assert list(flat.columns) == list(COLUMNS) and flat.empty
    tiny = detector.detect(np.random.default_rng(0).integers(0, 255, (5, 7), dtype=np.uint8), 0.5)
    assert list(tiny.columns) == list(COLUMNS)
