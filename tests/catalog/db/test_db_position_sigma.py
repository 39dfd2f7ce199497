"""catalog.db.position_sigma: the quadrature model error, its maximum-likelihood fit and the calibration table."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from catalog.db.position_sigma import (ModelError, PositionSigmaModel, calibration_by_source, fit_model_error, main,
                                       normalised_rms)


def _errors(model: ModelError, detector_sigma: float, n: int, seed: int) -> tuple[np.ndarray, ...]:
    """Gaussian per-axis centre errors of ``n`` craters (D 2-40 m) whose true sigma follows ``model``."""
    rng = np.random.default_rng(seed)
    diameter = rng.uniform(2.0, 40.0, n)
    sigma_det = np.full(n, detector_sigma)
    true_sigma = model.inflate(sigma_det, diameter)
    return rng.normal(0.0, true_sigma), rng.normal(0.0, true_sigma), sigma_det, diameter


def test_inflate_adds_in_quadrature_and_treats_nan_as_zero():
    model = ModelError(floor_m=0.3, diameter_frac=0.04)
    got = model.inflate(np.array([0.4, np.nan]), np.array([10.0, 10.0]))
    assert got == pytest.approx([np.sqrt(0.16 + 0.09 + 0.16), np.sqrt(0.09 + 0.16)])


def test_model_error_rejects_negative_terms():
    with pytest.raises(ValueError, match="floor_m"):
        ModelError(floor_m=-0.1, diameter_frac=0.0)


def test_fit_recovers_the_model_and_gives_unit_normalised_rms():
    truth = ModelError(floor_m=0.2, diameter_frac=0.04)
    dx, dy, sigma_det, diameter = _errors(truth, 0.15, 6000, seed=3)
    assert normalised_rms(dx, dy, sigma_det) > 2.0  # the detector sigma alone is overconfident
    fitted = fit_model_error(dx, dy, sigma_det, diameter)
    assert fitted.floor_m == pytest.approx(0.2, rel=0.15)
    assert fitted.diameter_frac == pytest.approx(0.04, rel=0.05)
    # checked on independent draws (another seed)
    dx, dy, sigma_det, diameter = _errors(truth, 0.15, 6000, seed=4)
    assert normalised_rms(dx, dy, fitted.inflate(sigma_det, diameter)) == pytest.approx(1.0, abs=0.03)


def test_fit_needs_enough_matches():
    with pytest.raises(ValueError, match="at least 10"):
        fit_model_error(np.zeros(3), np.zeros(3), np.ones(3), np.ones(3))


def test_apply_uses_the_role_model_and_checks_the_role():
    model = PositionSigmaModel(orbital=ModelError(1.0, 0.0), highres=ModelError(0.0, 0.1))
    craters = pd.DataFrame({"x_m": [0.0], "y_m": [0.0], "diameter_m": [10.0], "sigma_xy_m": [0.0]})
    assert model.apply(craters, "orbital").sigma_xy_m.item() == pytest.approx(1.0)
    assert model.apply(craters, "highres").sigma_xy_m.item() == pytest.approx(1.0)
    assert craters.sigma_xy_m.item() == 0.0  # a copy, the input is unchanged
    with pytest.raises(ValueError, match="role"):
        model.apply(craters, "lidar")


def test_calibration_by_source_reports_offsets_and_normalised_rms():
    errors = pd.DataFrame({"dx_m": [0.2, 0.4, -1.0, 1.0], "dy_m": [0.0, 0.0, 1.0, -1.0],
                           "sigma_xy_m": [0.1, 0.1, 1.0, 1.0], "source": ["a", "a", "b", "b"]})
    table = calibration_by_source(errors).set_index("source")
    assert table.loc["a", "mean dx m"] == pytest.approx(0.3) and table.loc["a", "matches"] == 2
    assert table.loc["a", "normalised rms"] == pytest.approx(np.sqrt((4 + 16) / 2 / 2))
    assert table.loc["b", "normalised rms"] == pytest.approx(1.0)
    assert table.loc["b", "rms y m"] == pytest.approx(1.0)


def test_cli_fits_each_role_of_a_build(tmp_path, capsys):
    rng = np.random.default_rng(5)
    n = 400
    truth = pd.DataFrame({"x_m": rng.uniform(0, 2000, n), "y_m": rng.uniform(0, 2000, n),
                          "diameter_m": rng.uniform(4.0, 30.0, n)})
    (tmp_path / "site" / "truth").mkdir(parents=True)
    truth.to_parquet(tmp_path / "site" / "truth" / "craters.parquet")
    for stage, sigma in (("orbital_detect", 0.5), ("ortho_detect", 0.2)):
        detections = truth.assign(x_m=truth.x_m + rng.normal(0, sigma, n), y_m=truth.y_m + rng.normal(0, sigma, n),
                                  sigma_xy_m=0.05, confidence=1.0)
        (tmp_path / stage).mkdir()
        detections.to_parquet(tmp_path / stage / "detections.parquet")
    assert main(["--build", str(tmp_path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [line.split(":")[0] for line in lines] == ["orbital", "highres"]
    assert all("-> 1.0" in line for line in lines)  # calibrated to unit normalised rms
    with pytest.raises(ValueError, match="missing"):
        main(["--build", str(tmp_path / "nowhere")])
