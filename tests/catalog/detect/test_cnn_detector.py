"""CnnDetector: the weights-missing error, input checks, and (committed weights) a rendered crater."""
from __future__ import annotations

import numpy as np
import pytest

from catalog.detect.cnn import COLUMNS, DEFAULT_WEIGHTS, CnnDetector
from catalog.detect.cnn.detector import native_bfloat16

needs_weights = pytest.mark.skipif(not DEFAULT_WEIGHTS.is_file(), reason="no committed weights (run `make train`)")


def test_missing_weights_names_the_path_and_make_train(tmp_path) -> None:
    missing = tmp_path / "nothing.pt"
    with pytest.raises(FileNotFoundError, match=r"nothing\.pt.*make train"):
        CnnDetector(weights=missing)


@pytest.fixture(scope="module")
def held_out_rendering():
    """A ``sim`` rendering whose seed (2024) was never used in training."""
    from catalog.detect.cnn.synthetic import render_sample

    return render_sample(seed=2024)


@needs_weights
def test_rendered_synthetic_craters_are_found_at_the_right_place_and_size(held_out_rendering) -> None:
    """A held-out ``sim`` rendering: most clear craters are matched by the project rule (centre and
    diameter within 0.25 D) and the matched sizes are unbiased."""
    from catalog.detect.matching import match_detections

    source = held_out_rendering
    det = CnnDetector(weights=DEFAULT_WEIGHTS, threads=2).detect(source.image, 0.5)
    assert list(det.columns) == list(COLUMNS)
    assert det["confidence"].between(0.0, 1.0).all()
    clear = source.craters[(source.craters[:, 2] >= 16) & (source.craters[:, 2] <= 150)]
    assert len(clear) >= 10
    result = match_detections(det[list(COLUMNS[:3])].to_numpy(), det["confidence"].to_numpy(), clear)
    assert result.truth_matched.mean() >= 0.6
    matched = result.det_truth_index[result.det_tp]
    rel = det["image_diameter_px"].to_numpy()[result.det_tp] / clear[matched, 2] - 1.0
    assert abs(float(np.median(rel))) < 0.1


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


@needs_weights
@pytest.mark.skipif(not native_bfloat16(), reason="CPU without native bfloat16")
def test_bfloat16_inference_agrees_with_float32(held_out_rendering) -> None:
    """The bfloat16 autocast path finds the same craters as float32 (positions, sizes, confidences)."""
    from dataclasses import replace

    from catalog.detect.matching import match_detections

    image = held_out_rendering.image[:256, :256]
    detector = CnnDetector(weights=DEFAULT_WEIGHTS, threads=2)
    detector.config = replace(detector.config, flip_tta=False, bfloat16=False)
    exact = detector.detect(image, 0.5)
    detector.config = replace(detector.config, bfloat16=True)
    fast = detector.detect(image, 0.5)
    assert len(exact) >= 5 and abs(len(fast) - len(exact)) <= max(2, 0.1 * len(exact))
    result = match_detections(fast[list(COLUMNS[:3])].to_numpy(), fast["confidence"].to_numpy(),
                              exact[list(COLUMNS[:3])].to_numpy())
    assert result.truth_matched.mean() >= 0.9
    dconf = fast["confidence"].to_numpy()[result.det_tp] - exact["confidence"].to_numpy()[
        result.det_truth_index[result.det_tp]]
    assert float(np.median(np.abs(dconf))) < 0.03
