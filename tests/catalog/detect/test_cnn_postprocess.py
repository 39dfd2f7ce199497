"""Heatmap decoding, circle IoU and circle NMS; targets decoded back to the craters they encode."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from catalog.detect.cnn.model import ModelConfig
from catalog.detect.cnn.postprocess import circle_iou, circle_nms, decode_peaks
from catalog.detect.cnn.targets import render_targets


def _output_from_targets(craters: np.ndarray, patch_px: int) -> torch.Tensor:
    t = render_targets(craters, patch_px, ModelConfig())
    p = np.clip(t.heat, 1e-4, 1 - 1e-4)
    return torch.from_numpy(np.concatenate([np.log(p / (1 - p))[None], t.regression]))


def test_decoding_rendered_targets_recovers_the_craters() -> None:
    craters = np.array([[20.3, 30.8, 9.0], [70.0, 64.4, 22.0], [100.6, 20.1, 40.0]])
    found = decode_peaks(_output_from_targets(craters, 128), stride=2, min_score=0.5)
    assert found.shape == (3, 4)
    found = found[np.argsort(found[:, 0])]
    np.testing.assert_allclose(found[:, :3], craters, atol=1e-3)
    assert np.all(found[:, 3] > 0.99)


def test_decoding_a_blank_heatmap_gives_nothing() -> None:
    out = torch.zeros(4, 32, 32)
    out[0] = -8.0
    assert decode_peaks(out, stride=2, min_score=0.05).shape == (0, 4)


def test_circle_iou_reference_values() -> None:
    a = np.array([0.0, 0.0, 10.0])
    others = np.array([[0.0, 0.0, 10.0], [20.0, 0.0, 10.0], [1.0, 0.0, 5.0]])
    np.testing.assert_allclose(circle_iou(a, others), [1.0, 0.0, 0.25], atol=1e-9)
    # two unit-radius circles one radius apart: lens area 2*pi/3 - sqrt(3)/2
    lens = 2 * np.pi / 3 - np.sqrt(3) / 2
    assert circle_iou(np.array([0.0, 0.0, 2.0]), np.array([[1.0, 0.0, 2.0]]))[0] == pytest.approx(
        lens / (2 * np.pi - lens))


def test_circle_nms_drops_duplicates_but_keeps_nested_craters() -> None:
    circles = np.array([[50.0, 50.0, 40.0, 0.9],    # big crater
                        [51.0, 49.0, 42.0, 0.6],    # its duplicate from another pyramid level
                        [55.0, 50.0, 8.0, 0.7],     # small crater on its floor
                        [150.0, 50.0, 10.0, 0.5]])  # unrelated
    keep = circle_nms(circles, iou_threshold=0.4)
    assert keep.tolist() == [0, 2, 3]
    assert circle_nms(np.zeros((0, 4)), 0.4).size == 0
