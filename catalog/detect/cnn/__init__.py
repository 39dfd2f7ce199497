"""Compact fully-convolutional crater detector (CenterNet-style), trained on ``sim`` and real NAC tiles.

``CnnDetector(DEFAULT_WEIGHTS).detect(image, resolution_m)`` returns pixel circles with a calibrated
confidence; ``python -m catalog.detect.train`` (``make train``) recreates the weights.
"""
from __future__ import annotations

from pathlib import Path

from catalog.detect.cnn.detector import COLUMNS, CnnDetector, InferenceConfig

DEFAULT_WEIGHTS: Path = Path(__file__).resolve().parents[3] / "models" / "crater_cnn" / "crater_cnn.pt"

__all__ = ["COLUMNS", "DEFAULT_WEIGHTS", "CnnDetector", "InferenceConfig"]
