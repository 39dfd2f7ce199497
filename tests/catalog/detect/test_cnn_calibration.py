"""Confidence calibration: recovers a known logistic relation; bad input is refused."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.special import expit, logit

from catalog.detect.cnn.calibration import Calibration, fit_calibration


def test_fit_recovers_known_parameters() -> None:
    rng = np.random.default_rng(0)
    score = rng.uniform(0.02, 0.98, 20000)
    diameter = np.exp(rng.uniform(np.log(6), np.log(200), score.size))
    truth = Calibration(a=1.5, b=-0.5, c=1.0)
    is_true = rng.random(score.size) < truth.apply(score, diameter)
    fit = fit_calibration(score, diameter, is_true)
    assert fit.a == pytest.approx(1.5, abs=0.1)
    assert fit.b == pytest.approx(-0.5, abs=0.1)
    assert fit.c == pytest.approx(1.0, abs=0.3)


def test_identity_and_monotone() -> None:
    score = np.array([0.1, 0.5, 0.9])
    np.testing.assert_allclose(Calibration().apply(score, np.ones(3)), score)
    out = Calibration(a=2.0, b=0.3, c=-1.0).apply(score, np.full(3, 10.0))
    assert np.all(np.diff(out) > 0) and np.all((out > 0) & (out < 1))
    np.testing.assert_allclose(out, expit(2.0 * logit(score) + 0.3 * np.log(10.0) - 1.0))


def test_degenerate_labels_are_refused() -> None:
    with pytest.raises(ValueError, match="is_true"):
        fit_calibration(np.full(50, 0.5), np.full(50, 10.0), np.ones(50, bool))
