"""Result type shared by the onboard crater detectors."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

_COLUMNS = ("x_forward_m", "y_left_m", "diameter_m", "sigma_m", "confidence", "depth_m", "catalog_id")


@dataclass(frozen=True)
class CraterDetections:
    """Craters found in one scan, in the rover frame (x forward, y left, metres).

    ``sigma_m`` is the 1-sigma horizontal position uncertainty of each centre, ``confidence`` is in [0, 1],
    ``depth_m`` is the fitted rim-to-floor depth and ``catalog_id`` the id of the catalog crater a
    prior-guided fit started from (-1 for craters found by the blind search).
    """

    x_forward_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    y_left_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    diameter_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    sigma_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    confidence: np.ndarray = field(default_factory=lambda: np.zeros(0))
    depth_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    catalog_id: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))

    def __post_init__(self) -> None:
        sizes = {len(getattr(self, c)) for c in _COLUMNS}
        if len(sizes) != 1:
            raise ValueError(f"CraterDetections: columns have different lengths {sorted(sizes)}")

    def __len__(self) -> int:
        return len(self.x_forward_m)

    @classmethod
    def from_rows(cls, rows: list[dict[str, float]]) -> CraterDetections:
        """Build from a list of dicts keyed by the column names (missing ``catalog_id`` = -1)."""
        if not rows:
            return cls()
        cols = {c: np.array([r.get(c, -1) for r in rows], dtype=np.int64 if c == "catalog_id" else float)
                for c in _COLUMNS}
        return cls(**cols)

    def as_array(self) -> np.ndarray:
        """(k, 4) float array ``x_forward_m, y_left_m, diameter_m, sigma_m`` as the localizers take it."""
        return np.column_stack([self.x_forward_m, self.y_left_m, self.diameter_m, self.sigma_m]).reshape(-1, 4)

    def select(self, mask: np.ndarray) -> CraterDetections:
        """The subset of detections where ``mask`` is true."""
        return CraterDetections(**{c: getattr(self, c)[mask] for c in _COLUMNS})

    @staticmethod
    def concat(parts: list[CraterDetections]) -> CraterDetections:
        """Concatenate several detection sets."""
        parts = [p for p in parts if len(p)]
        if not parts:
            return CraterDetections()
        return CraterDetections(**{c: np.concatenate([getattr(p, c) for p in parts]) for c in _COLUMNS})
