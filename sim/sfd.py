"""Crater size-frequency distributions: a broken power law, sampling, and real counts (.scc).

The default distribution is fitted to real counts from ``../shared/data``: between 6 and 20 m it follows the
CE-4 NAC labels (``lro_nac_ce4``: N(>20 m) ~ 116 per km^2, cumulative slope ~2.45, i.e. ~3500 craters per
km^2 with D > 5 m, against > 10^3 for young mare); below 6 m it meets the empirical equilibrium N = 10^-1.1
D^-2 per m^2 (slope 2); above 20 m the slope 2.2 reaches the Chang'e-6 vicinity count at 200 m (0.7 per km^2).
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class SizeFrequency:
    """Cumulative crater density N(>D) per km^2, piecewise power law in the diameter D (metres).

    ``slopes[k]`` is the cumulative slope -dlogN/dlogD on the k-th interval cut by ``breaks_m``; the curve
    passes through ``n_ref_per_km2`` at ``d_ref_m``.
    """

    n_ref_per_km2: float = 116.0                    # N(>d_ref) per km^2 (CE-4 NAC labels at 20 m)
    d_ref_m: float = 20.0
    breaks_m: tuple[float, ...] = (6.0, 20.0)       # diameters where the slope changes (ascending)
    slopes: tuple[float, ...] = (2.0, 2.45, 2.2)    # equilibrium / CE-4 labels / towards the CE-6 count

    def __post_init__(self) -> None:
        if not (self.n_ref_per_km2 > 0 and self.d_ref_m > 0):
            raise ValueError(f"SizeFrequency: n_ref_per_km2 and d_ref_m must be > 0, got "
                             f"{self.n_ref_per_km2}, {self.d_ref_m}")
        if len(self.slopes) != len(self.breaks_m) + 1 or min(self.slopes) <= 0:
            raise ValueError("SizeFrequency: need len(slopes) == len(breaks_m) + 1 and slopes > 0")
        if list(self.breaks_m) != sorted(self.breaks_m) or (self.breaks_m and self.breaks_m[0] <= 0):
            raise ValueError(f"SizeFrequency.breaks_m must be positive and ascending, got {self.breaks_m}")

    def _log_n(self, log_d: np.ndarray) -> np.ndarray:
        edges = np.concatenate([[-np.inf], np.log(self.breaks_m), [np.inf]])
        log_ref = np.log(self.d_ref_m)
        out = np.full(np.shape(log_d), np.log(self.n_ref_per_km2))
        for k, slope in enumerate(self.slopes):
            lo, hi = edges[k], edges[k + 1]
            out -= slope * (np.clip(log_d, lo, hi) - np.clip(log_ref, lo, hi))
        return out

    def cumulative(self, d_m: np.ndarray | float) -> np.ndarray:
        """N(>D) per km^2 for diameters ``d_m`` (metres)."""
        return np.exp(self._log_n(np.log(np.asarray(d_m, dtype=float))))

    def sample(self, area_km2: float, d_min_m: float, d_max_m: float, rng: np.random.Generator) -> np.ndarray:
        """Poisson draw of crater diameters (metres) in [d_min_m, d_max_m) over ``area_km2``."""
        if not 0 < d_min_m < d_max_m:
            raise ValueError(f"crater diameter range must satisfy 0 < d_min < d_max, got {d_min_m}, {d_max_m}")
        n_lo, n_hi = float(self.cumulative(d_min_m)), float(self.cumulative(d_max_m))
        count = rng.poisson((n_lo - n_hi) * area_km2)
        # inverse-CDF sampling; log N is piecewise linear in log D, so interpolation on a grid holding the
        # breaks is exact
        log_d = np.union1d(np.linspace(np.log(d_min_m), np.log(d_max_m), 64), np.log(self.breaks_m))
        log_d = log_d[(log_d >= np.log(d_min_m)) & (log_d <= np.log(d_max_m))]
        log_n = self._log_n(log_d)
        target = np.log(rng.uniform(n_hi, n_lo, size=count))
        return np.exp(np.interp(target, log_n[::-1], log_d[::-1]))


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
