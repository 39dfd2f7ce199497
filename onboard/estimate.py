"""The estimators' common output and input checks (detections, odometry, priors)."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from onboard.geometry import Pose

Status = Literal["tracking", "lost"]


@dataclass(frozen=True)
class Estimate:
    """A pose estimate in the map frame.

    ``cov`` is the 3x3 covariance of (x, y, heading) in m^2, m^2, rad^2. ``status`` is ``"lost"`` while the
    estimator has no converged absolute fix (global search still running, or the position spread too wide).
    ``n_matched`` counts detections of the last update explained by a catalog crater; ``neff`` is the particle
    filter's effective sample size (``nan`` for estimators without particles).
    """

    pose: Pose
    cov: np.ndarray
    status: Status
    n_matched: int = 0
    neff: float = float("nan")

    @property
    def position_std_m(self) -> float:
        """Square root of the largest eigenvalue of the position covariance, metres."""
        return position_std_m(self.cov)


def position_std_m(cov: np.ndarray) -> float:
    """Largest 1-sigma position standard deviation (m) of a pose covariance (top-left 2x2 block in m^2), in closed
    form (a 2x2 eigenvalue: cheaper than a LAPACK call in the per-update paths)."""
    a, b, d = float(cov[0, 0]), float(cov[0, 1]), float(cov[1, 1])
    return float(np.sqrt(max(0.5 * (a + d) + np.hypot(0.5 * (a - d), b), 0.0)))


def check_detections(detections: np.ndarray, name: str = "detections") -> np.ndarray:
    """Validate detections (k, 3|4): x_forward_m, y_left_m, diameter_m[, sigma_m]; return a float64 copy.

    ``k`` may be 0 (an empty array of any shape with 0 elements is accepted). Raises ValueError on wrong shape,
    non-finite values, or non-positive diameters or sigmas.
    """
    d = np.asarray(detections, dtype=np.float64)
    if d.size == 0:
        return np.zeros((0, 4))
    if d.ndim != 2 or d.shape[1] not in (3, 4):
        raise ValueError(f"{name}: expected shape (k, 3) or (k, 4), got {d.shape}")
    if not np.all(np.isfinite(d)):
        raise ValueError(f"{name}: contains NaN or inf")
    if np.any(d[:, 2:] <= 0):
        raise ValueError(f"{name}: diameters and sigmas must be > 0")
    if d.shape[1] == 3:
        d = np.column_stack([d, np.full(len(d), np.nan)])
    return d


def check_finite(name: str, *values: float) -> None:
    """Raise ValueError naming ``name`` if any of ``values`` is NaN or inf."""
    if not np.all(np.isfinite(values)):
        raise ValueError(f"{name}: values must be finite, got {values}")


def check_prior(prior: Pose, prior_sigma: tuple[float, float, float]) -> np.ndarray:
    """Validate a prior pose and its 1-sigma (m, m, rad); return the diagonal prior covariance (3x3)."""
    check_finite("prior", prior.x, prior.y, prior.heading)
    sig = np.asarray(prior_sigma, dtype=np.float64)
    if sig.shape != (3,) or not np.all(np.isfinite(sig)) or np.any(sig <= 0):
        raise ValueError(f"prior_sigma: expected three finite values > 0 (m, m, rad), got {prior_sigma}")
    return np.diag(sig**2)
