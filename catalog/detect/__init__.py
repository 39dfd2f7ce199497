"""Crater detection on orbital images and DEMs: CNN and classical detectors, fusion, measurements.

``detect_craters`` (``catalog.detect.pipeline``) is the entry point; ``python -m catalog detect``
its command line; ``python -m catalog.detect.evaluate`` the evaluation tool.
"""
from catalog.detect.pipeline import METHODS, OUTPUT_COLUMNS, DetectConfig, LowSunCut, detect_craters

__all__ = ["METHODS", "OUTPUT_COLUMNS", "DetectConfig", "LowSunCut", "detect_craters"]
