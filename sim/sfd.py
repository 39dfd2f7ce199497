"""Crater size-frequency distributions: a piecewise power law, sampling, and real counts (.scc).

The default distribution is calibrated on real counts shipped in ``../shared/data/crater_counts``:
above 100 m it follows the Chang'e-6 vicinity count (N(>100 m) ~ 4.7 per km^2, cumulative slope ~2.7),
below 100 m it follows the equilibrium slope of -2 seen on mature mare, which gives ~1900 craters per km^2
with D > 5 m (young mare: > 10^3 per km^2).
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class SizeFrequency:
    """Cumulative crater density N(>D) per km^2 as a broken power law in D (metres).

    ``N(>D) = n_break_per_km2 * (D / d_break_m) ** -slope_small`` for D < d_break_m and
    ``... ** -slope_large`` above it.
    """

    n_break_per_km2: float = 4.7   # N(>d_break) per km^2 (CE-6 vicinity count at 100 m)
    d_break_m: float = 100.0       # diameter where the slope changes (m)
    slope_small: float = 2.0       # cumulative slope below d_break (equilibrium)
    slope_large: float = 2.7       # cumulative slope above d_break (production, CE-6 fit)

    def __post_init__(self) -> None:
        for name in ("n_break_per_km2", "d_break_m", "slope_small", "slope_large"):
            if not getattr(self, name) > 0:
                raise ValueError(f"SizeFrequency.{name} must be > 0, got {getattr(self, name)}")

    def cumulative(self, d_m: np.ndarray | float) -> np.ndarray:
        """N(>D) per km^2 for diameters ``d_m`` (metres)."""
        d = np.asarray(d_m, dtype=float)
        slope = np.where(d < self.d_break_m, self.slope_small, self.slope_large)
        return self.n_break_per_km2 * (d / self.d_break_m) ** -slope

    def sample(self, area_km2: float, d_min_m: float, d_max_m: float, rng: np.random.Generator) -> np.ndarray:
        """Poisson draw of crater diameters (metres) in [d_min_m, d_max_m) over ``area_km2``."""
        if not 0 < d_min_m < d_max_m:
            raise ValueError(f"crater diameter range must satisfy 0 < d_min < d_max, got {d_min_m}, {d_max_m}")
        n_lo, n_hi = float(self.cumulative(d_min_m)), float(self.cumulative(d_max_m))
        count = rng.poisson((n_lo - n_hi) * area_km2)
        # inverse-CDF sampling on the cumulative density
        n = rng.uniform(n_hi, n_lo, size=count)
        return self._inverse(n)

    def _inverse(self, n_per_km2: np.ndarray) -> np.ndarray:
        """Diameter (m) whose cumulative density is ``n_per_km2``."""
        ratio = n_per_km2 / self.n_break_per_km2
        slope = np.where(ratio > 1.0, self.slope_small, self.slope_large)
        return self.d_break_m * ratio ** (-1.0 / slope)


def read_scc(path: str | Path) -> tuple[np.ndarray, float]:
    """Read a craterstats spatial crater count: (diameters in metres, counting area in km^2)."""
    path = Path(path)
    text = path.read_text(encoding="utf-8", errors="replace")
    area = re.search(r"Area_size\s+1\s*=\s*([0-9.eE+-]+)", text)
    start = text.find("crater = {")
    if area is None or start < 0:
        raise ValueError(f"{path}: not a craterstats .scc file (no Area_size or crater table)")
    body = text[start:].split("\n", 1)[1]
    body = body[: body.find("}")] if "}" in body else body
    diam_km = [float(line.split()[0]) for line in body.splitlines() if line.strip()]
    return np.asarray(diam_km, dtype=float) * 1000.0, float(area.group(1))


def cumulative_density(diameters_m: np.ndarray, area_km2: float, bins_m: np.ndarray) -> np.ndarray:
    """Observed N(>D) per km^2 at each diameter in ``bins_m``."""
    d = np.sort(np.asarray(diameters_m, dtype=float))
    return (d.size - np.searchsorted(d, bins_m, side="left")) / area_km2
