"""Confidence calibration: Platt-style logistic map from raw peak score and size to P(true crater)."""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np
from scipy.optimize import minimize
from scipy.special import expit, logit


@dataclass(frozen=True)
class Calibration:
    """``confidence = sigmoid(a * logit(score) + b * log(diameter_px) + c)``; the identity by default."""

    a: float = 1.0
    b: float = 0.0
    c: float = 0.0

    def apply(self, score: np.ndarray, diameter_px: np.ndarray) -> np.ndarray:
        """Calibrated confidence in [0, 1] for raw heatmap ``score`` and diameter (input pixels)."""
        s = np.clip(np.asarray(score, float), 1e-6, 1.0 - 1e-6)
        return expit(self.a * logit(s) + self.b * np.log(np.asarray(diameter_px, float)) + self.c)

    def to_dict(self) -> dict:
        """JSON-ready dictionary."""
        return asdict(self)


def fit_calibration(score: np.ndarray, diameter_px: np.ndarray, is_true: np.ndarray) -> Calibration:
    """Maximum-likelihood :class:`Calibration` from detections labelled true/false by matching."""
    s = logit(np.clip(np.asarray(score, float), 1e-6, 1.0 - 1e-6))
    ld = np.log(np.asarray(diameter_px, float))
    y = np.asarray(is_true, float)
    if y.size < 10 or y.min() == y.max():
        raise ValueError("is_true: calibration needs at least 10 detections with both outcomes")

    def nll(theta: np.ndarray) -> float:
        z = theta[0] * s + theta[1] * ld + theta[2]
        return float(np.mean(np.logaddexp(0.0, z) - y * z))

    fit = minimize(nll, np.array([1.0, 0.0, 0.0]), method="Nelder-Mead", options={"xatol": 1e-6, "fatol": 1e-9})
    return Calibration(*map(float, fit.x))
