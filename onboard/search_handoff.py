"""Predict/update plumbing shared by the estimators: hand-off between global search and local tracking.

While a global constellation search runs (``self._global``), odometry and detections go to it. Once it accepts a
fix, the estimator starts from the fix and replays the drive the search stored, then tracks locally.
"""
from __future__ import annotations

import logging

import numpy as np

from onboard.estimate import check_detections, check_finite
from onboard.global_loc import GlobalFix, GlobalLocalizer

log = logging.getLogger(__name__)


class GlobalSearchHandoff:
    """Base of ``ParticleFilter`` and ``ParametricLocalizer``; subclasses implement the three ``_`` hooks."""

    _global: GlobalLocalizer | None
    _n_matched: int

    @property
    def searching(self) -> bool:
        """True while the global constellation search runs (no absolute fix yet)."""
        return self._global is not None

    def predict(self, dx: float, dy: float, dheading: float) -> None:
        """Propagate by an odometry increment: ``dx`` forward, ``dy`` left (m, rover frame), ``dheading`` (rad)."""
        check_finite("predict(dx, dy, dheading)", dx, dy, dheading)
        if self._global is not None:
            self._global.predict(dx, dy, dheading)
        else:
            self._propagate(dx, dy, dheading)

    def update(self, detections: np.ndarray, sightings: np.ndarray | None = None) -> None:
        """Fuse detections (k, 3|4): x_forward_m, y_left_m, diameter_m[, sigma_m] (rover frame); k may be 0.

        ``sightings`` (k,) int, optional: for a detection already matched to a catalog crater (a prior-guided fit),
        which sighting of that crater it is (1 = first), 0 where unknown; it sets the detection's likelihood
        exponent (``MeasurementConfig.sighting_exponents``). None = all unknown.
        """
        det = check_detections(detections)
        if sightings is not None:
            sightings = np.asarray(sightings, dtype=np.int64).reshape(-1)
            if len(sightings) != len(det) or np.any(sightings < 0):
                raise ValueError(f"sightings: expected {len(det)} counts >= 0, got {sightings.tolist()}")
        self._update(det, sightings)

    def _update(self, det: np.ndarray, sightings: np.ndarray | None = None) -> None:
        """``update`` for detections already checked (k, 4; NaN sigma = default) and their sighting counts."""
        if self._global is None:
            self._update_local(det, sightings)
            return
        fix = self._global.update(det)
        self._n_matched = 0
        if fix is None:
            return
        log.info("global fix accepted at (%.1f, %.1f)", fix.pose[0], fix.pose[1])
        self._start_from_fix(fix)
        for increment, past in fix.replay:
            if past is None:
                self.predict(*increment)
            else:
                self._update(past)

    # -- hooks ----------------------------------------------------------------------------------------------------
    def _propagate(self, dx: float, dy: float, dheading: float) -> None:
        """Local-tracking motion update (rover-frame increment)."""
        raise NotImplementedError

    def _update_local(self, det: np.ndarray, sightings: np.ndarray | None) -> None:
        """Local-tracking measurement update with checked detections (k, 4) and their sighting counts (or None)."""
        raise NotImplementedError

    def _start_from_fix(self, fix: GlobalFix) -> None:
        """Re-initialise local tracking from an accepted global fix (``fix.start``, ``fix.start_cov``)."""
        raise NotImplementedError
