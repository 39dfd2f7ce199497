"""Heatmap decoding and circle NMS; targets decoded back to the craters they encode."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from catalog.detect.cnn.model import ModelConfig
from catalog.detect.circles import circle_iou
from catalog.detect.cnn.postprocess import circle_nms, decode_peaks
from catalog.detect.cnn.targets import render_targets


def _output_from_targets(craters: np.ndarray, patch_px: int, model: ModelConfig) -> torch.Tensor:
    t = render_targets(craters, patch_px, model)
    p = np.clip(t.heat, 1e-4, 1 - 1e-4)
    return torch.from_numpy(np.concatenate([np.log(p / (1 - p))[None], t.regression]))


@pytest.mark.parametrize("stride", [2, 4])
def test_decoding_rendered_targets_recovers_the_craters(stride: int) -> None:
    craters = np.array([[20.3, 30.8, 9.0], [70.0, 64.4, 22.0], [100.6, 20.1, 40.0]])
    model = ModelConfig(stride=stride)
    found = decode_peaks(_output_from_targets(craters, 128, model), stride=stride, min_score=0.5)
    assert found.shape == (3, 4)
    found = found[np.argsort(found[:, 0])]
    np.testing.assert_allclose(found[:, :3], craters, atol=1e-3)
    assert np.all(found[:, 3] > 0.99)


def test_decoding_a_blank_heatmap_gives_nothing() -> None:
    out = torch.zeros(4, 32, 32)
    out[0] = -8.0
    assert decode_peaks(out, stride=2, min_score=0.05).shape == (0, 4)


def test_circle_nms_drops_duplicates_but_keeps_nested_craters() -> None:
    circles = np.array([[50.0, 50.0, 40.0, 0.9],    # big crater
                        [51.0, 49.0, 42.0, 0.6],    # its duplicate from another pyramid level
                        [55.0, 50.0, 8.0, 0.7],     # small crater on its floor
                        [150.0, 50.0, 10.0, 0.5]])  # unrelated
    keep = circle_nms(circles, iou_threshold=0.4)
    assert keep.tolist() == [0, 2, 3]
    assert circle_nms(np.zeros((0, 4)), 0.4).size == 0


def _greedy_reference(circles: np.ndarray, iou_threshold: float) -> list[int]:
    """Textbook greedy NMS: visit by score, drop everything overlapping a kept circle too much."""
    suppressed, keep = np.zeros(len(circles), bool), []
    for i in np.argsort(-circles[:, 3], kind="stable"):
        if not suppressed[i]:
            keep.append(int(i))
            suppressed |= circle_iou(circles[i, :3], circles[:, :3]) > iou_threshold
    return keep


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_circle_nms_equals_the_greedy_reference_on_crowded_scenes(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 600
    circles = np.column_stack([rng.uniform(0, 400, n), rng.uniform(0, 400, n),
                               np.minimum(6.0 * rng.random(n) ** -0.6, 300.0), rng.random(n)])
    circles = np.concatenate([circles, circles[:100] + [1.0, -1.0, 2.0, -0.01]])  # near-duplicates
    keep = circle_nms(circles, iou_threshold=0.4)
    assert keep.tolist() == _greedy_reference(circles, 0.4)
    assert len(keep) < len(circles) - 90
