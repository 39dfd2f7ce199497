"""The stricter confidence cut of images lit from near the horizon (``pipeline.LowSunCut``)."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from catalog.detect import pipeline
from catalog.detect.pipeline import DetectConfig, LowSunCut, detect_craters


def test_the_cut_applies_above_its_incidence_in_its_label_styles_only():
    cut = LowSunCut()
    assert cut.applies(82.5, "nac")
    assert not cut.applies(76.9, "nac")
    assert not cut.applies(80.0, "nac")
    assert not cut.applies(82.5, "visible")
    assert not cut.applies(None, "nac")


@pytest.fixture
def stub_detectors(monkeypatch):
    """The CNN reports three circles of confidence 0.3 / 0.55 / 0.9; the classical detectors nothing, with the sun
    incidence they were given (as the image detector does)."""
    cnn = pd.DataFrame({"image_col_px": [20.0, 60.0, 100.0], "image_row_px": [30.0, 60.0, 90.0],
                        "image_diameter_px": [12.0, 14.0, 16.0], "confidence": [0.3, 0.55, 0.9]})
    monkeypatch.setattr(pipeline, "_run_cnn", lambda *args, **kwargs: cnn.copy())
    monkeypatch.setattr(pipeline, "_detect_classical",
                        lambda image, dem, grid, azimuth, incidence, config: ({}, azimuth, incidence))


@pytest.mark.parametrize("incidence, style, expected", [(70.0, "nac", [0.9, 0.55, 0.3]), (83.0, "nac", [0.9, 0.55]),
                                                        (83.0, "visible", [0.9, 0.55, 0.3])])
def test_low_sun_images_keep_only_confident_detections(stub_detectors, incidence, style, expected):
    config = DetectConfig(image_rim=None, cnn_label_style=style,
                          fusion=pipeline.FusionConfig(cnn_solo_min_confidence=0.0))
    found = detect_craters(image=np.zeros((128, 128), np.float32), resolution_m=0.5, sun_azimuth_deg=90.0,
                           sun_incidence_deg=incidence, config=config)
    assert found["confidence"].tolist() == pytest.approx(expected)


def test_the_cut_can_be_switched_off(stub_detectors):
    config = DetectConfig(image_rim=None, low_sun=None, fusion=pipeline.FusionConfig(cnn_solo_min_confidence=0.0))
    found = detect_craters(image=np.zeros((128, 128), np.float32), resolution_m=0.5, sun_azimuth_deg=90.0,
                           sun_incidence_deg=85.0, config=config)
    assert len(found) == 3
