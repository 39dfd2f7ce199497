"""Calibrated crater-centre uncertainty: the detector's ``sigma_xy_m`` plus a model error, in quadrature.

A detector's centre sigma comes from its circle fit alone (often just its floor), so it misses what the
fit cannot see: rims overprinted by neighbours and roughness, and the shading that moves the apparent
rim. The catalogued 1-sigma per axis (metres, site CRS) is therefore

    sigma_xy_m = sqrt(sigma_detector^2 + floor_m^2 + (diameter_frac * diameter_m)^2)

with one :class:`ModelError` per source role (the orbital map, the high-resolution descent ortho).
The defaults were fitted (:func:`fit_model_error`, maximum likelihood) on the current detector's
detections of the demo site (seed 7) and checked on the loop2k site (seed 8); see
docs/benchmarks/map.md. Refit with ``python -m catalog.db.position_sigma --build build/SITE``.
"""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.optimize import minimize

from catalog.db.evaluate import compare_to_truth
from catalog.detect.matching import MatchConfig


@dataclass(frozen=True)
class ModelError:
    """Centre error the detector sigma does not account for, per axis: ``floor_m`` (metres) plus
    ``diameter_frac`` times the diameter, added in quadrature."""

    floor_m: float
    diameter_frac: float

    def __post_init__(self) -> None:
        if not (np.isfinite(self.floor_m) and self.floor_m >= 0 and np.isfinite(self.diameter_frac)
                and self.diameter_frac >= 0):
            raise ValueError(f"ModelError: floor_m and diameter_frac must be finite and >= 0, got {self}")

    def inflate(self, sigma_xy_m: np.ndarray, diameter_m: np.ndarray) -> np.ndarray:
        """Calibrated per-axis sigma (m) of centres with detector sigma ``sigma_xy_m`` and ``diameter_m``;
        a NaN detector sigma counts as 0."""
        sigma = np.nan_to_num(np.asarray(sigma_xy_m, float), nan=0.0)
        return np.sqrt(sigma ** 2 + self.floor_m ** 2 + (self.diameter_frac * np.asarray(diameter_m, float)) ** 2)


@dataclass(frozen=True)
class PositionSigmaModel:
    """Model error per source role. orbital: NAC-like orbital map detections (0.10 m + 0.034 D);
    highres: descent-ortho detections (0.15 m + 0.046 D). Fitted on demo seed 7 (docs/benchmarks/map.md)."""

    orbital: ModelError = ModelError(floor_m=0.10, diameter_frac=0.034)
    highres: ModelError = ModelError(floor_m=0.15, diameter_frac=0.046)

    def apply(self, craters: pd.DataFrame, role: str) -> pd.DataFrame:
        """Copy of ``craters`` with ``sigma_xy_m`` calibrated for ``role`` ("orbital" or "highres")."""
        if role not in ("orbital", "highres"):
            raise ValueError(f"role: expected 'orbital' or 'highres', got {role!r}")
        if craters.empty:
            return craters
        detector_sigma = craters["sigma_xy_m"] if "sigma_xy_m" in craters else np.zeros(len(craters))
        return craters.assign(sigma_xy_m=getattr(self, role).inflate(detector_sigma, craters.diameter_m))


def normalised_rms(dx_m: np.ndarray, dy_m: np.ndarray, sigma_xy_m: np.ndarray) -> float:
    """RMS of the per-axis centre errors divided by their 1-sigma (1 for honest sigmas)."""
    z2 = (np.asarray(dx_m, float) ** 2 + np.asarray(dy_m, float) ** 2) / np.asarray(sigma_xy_m, float) ** 2
    return float(np.sqrt(np.mean(z2) / 2.0))


def calibration_by_source(errors: pd.DataFrame) -> pd.DataFrame:
    """Per ``source`` of matched centre errors (the ``errors`` of ``compare_to_truth``, with ``sigma_xy_m``):
    matches, mean offset dx / dy (m), rms per axis (m), median sigma_xy_m (m) and the normalised rms."""
    if errors.empty or "sigma_xy_m" not in errors:
        raise ValueError("errors: need matched craters with a sigma_xy_m column")
    sources = errors["source"] if "source" in errors else pd.Series("all", index=errors.index)
    rows = []
    for source, group in errors.groupby(sources):
        dx, dy, sigma = group.dx_m.to_numpy(), group.dy_m.to_numpy(), group.sigma_xy_m.to_numpy(float)
        rows.append({"source": source, "matches": len(group), "mean dx m": dx.mean(), "mean dy m": dy.mean(),
                     "rms x m": np.sqrt(np.mean(dx ** 2)), "rms y m": np.sqrt(np.mean(dy ** 2)),
                     "median sigma_xy m": float(np.median(sigma)), "normalised rms": normalised_rms(dx, dy, sigma)})
    return pd.DataFrame(rows)


def fit_model_error(dx_m: np.ndarray, dy_m: np.ndarray, sigma_xy_m: np.ndarray, diameter_m: np.ndarray) -> ModelError:
    """Maximum-likelihood :class:`ModelError` of centre errors ``dx_m``, ``dy_m`` (metres, zero-mean
    Gaussian per axis) given the detector sigmas and the diameters (metres)."""
    dx, dy = np.asarray(dx_m, float), np.asarray(dy_m, float)
    if len(dx) < 10:
        raise ValueError(f"dx_m: need at least 10 matched craters to fit a model error, got {len(dx)}")
    s2 = np.nan_to_num(np.asarray(sigma_xy_m, float), nan=0.0) ** 2
    d2 = np.asarray(diameter_m, float) ** 2
    e2 = (dx ** 2 + dy ** 2) / 2.0

    def negative_log_likelihood(log_params: np.ndarray) -> float:
        floor2, frac2 = np.exp(2.0 * log_params)
        variance = s2 + floor2 + frac2 * d2 + 1e-12
        return float(np.sum(np.log(variance) + e2 / variance))

    start = np.log([max(np.sqrt(np.median(e2)), 1e-3), 0.02])
    best = minimize(negative_log_likelihood, start, method="Nelder-Mead", options={"xatol": 1e-4, "fatol": 1e-6})
    floor, frac = np.exp(best.x)
    return ModelError(floor_m=round(float(floor), 3), diameter_frac=round(float(frac), 4))


def centre_errors(detections: pd.DataFrame, truth: pd.DataFrame, min_diameter_m: float = 2.0,
                  floor_m: float = 0.75) -> pd.DataFrame:
    """Signed centre errors (metres) of the detections matched to the truth, by the rules of
    :func:`catalog.db.evaluate.compare_to_truth` (craters >= ``min_diameter_m``, position and diameter
    tolerance 0.25 D with a floor of ``floor_m``); its ``errors`` table."""
    matching = MatchConfig(floor_px=floor_m)  # catalogue coordinates are metres: one "pixel" is 1 m
    return compare_to_truth(detections, truth, min_diameter_m, np.array([min_diameter_m, np.inf]), matching).errors


#: (role, stage folder) of the per-source detection tables of a site build
ROLE_STAGES = (("orbital", "orbital_detect"), ("highres", "ortho_detect"))


def main(argv: list[str] | None = None) -> int:
    """Fit and print the model error per source role on a built synthetic site (``build/SITE``)."""
    parser = argparse.ArgumentParser(prog="python -m catalog.db.position_sigma", description=main.__doc__)
    parser.add_argument("--build", required=True, help="a synthetic site's build folder, e.g. build/demo")
    args = parser.parse_args(argv)
    build = Path(args.build)
    truth_path = build / "site" / "truth" / "craters.parquet"
    if not truth_path.exists():
        raise ValueError(f"--build: {truth_path} is missing (a synthetic site with truth is needed)")
    truth = pd.read_parquet(truth_path)
    for role, stage in ROLE_STAGES:
        path = build / stage / "detections.parquet"
        errors = centre_errors(pd.read_parquet(path), truth)
        model = fit_model_error(errors.dx_m, errors.dy_m, errors.sigma_xy_m, errors.diameter_m)
        calibrated = model.inflate(errors.sigma_xy_m, errors.diameter_m)
        print(f"{role}: {model} from {len(errors)} matches in {path}; normalised rms "
              f"{normalised_rms(errors.dx_m, errors.dy_m, errors.sigma_xy_m):.2f} -> "
              f"{normalised_rms(errors.dx_m, errors.dy_m, calibrated):.2f}; mean offset "
              f"({errors.dx_m.mean():+.3f}, {errors.dy_m.mean():+.3f}) m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
