"""Crater size-frequency statistics: cumulative SFD, R-plot and a power-law fit (diameters in metres,
areas in km^2, densities per km^2), as planetary crater counts are usually presented."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

SQRT2 = np.sqrt(2.0)


def cumulative_sfd(diameters_m: np.ndarray, area_km2: float) -> tuple[np.ndarray, np.ndarray]:
    """(D descending, N(>= D) per km^2): the cumulative density at each crater's diameter."""
    if not area_km2 > 0:
        raise ValueError(f"area_km2: must be > 0, got {area_km2}")
    d = np.sort(np.asarray(diameters_m, float))[::-1]
    return d, np.arange(1, len(d) + 1) / area_km2


def sqrt2_bins(d_min_m: float, d_max_m: float) -> np.ndarray:
    """Bin edges spaced by a factor sqrt(2) covering [d_min_m, d_max_m] (the standard R-plot bins)."""
    k0, k1 = np.floor(2 * np.log2(d_min_m)), np.ceil(2 * np.log2(d_max_m))
    return SQRT2 ** np.arange(k0, k1 + 1)


def r_plot(diameters_m: np.ndarray, area_km2: float, edges_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Relative (R) plot: (geometric bin centre D, R = D^3 n / (A (D_b - D_a)), its Poisson 1-sigma),
    with D in km as in the Crater Analysis Techniques Working Group convention; empty bins give NaN."""
    counts, _ = np.histogram(np.asarray(diameters_m, float), bins=edges_m)
    a_km, b_km = edges_m[:-1] / 1000.0, edges_m[1:] / 1000.0
    centre = np.sqrt(a_km * b_km)
    scale = centre ** 3 / (area_km2 * (b_km - a_km))
    r = np.where(counts > 0, counts * scale, np.nan)
    return centre * 1000.0, r, np.where(counts > 0, np.sqrt(counts) * scale, np.nan)


@dataclass(frozen=True)
class PowerLaw:
    """N(>= D) = density_at_1m * D^slope (D in m, per km^2), fitted on D >= d_min_m from n craters;
    slope_sigma: its 1-sigma (maximum-likelihood estimate)."""

    slope: float
    slope_sigma: float
    density_at_1m: float
    d_min_m: float
    n: int

    def cumulative(self, d_m: np.ndarray) -> np.ndarray:
        """Fitted N(>= D) per km^2."""
        return self.density_at_1m * np.asarray(d_m, float) ** self.slope


def fit_power_law(diameters_m: np.ndarray, area_km2: float, d_min_m: float) -> PowerLaw:
    """Maximum-likelihood power law of the cumulative SFD above ``d_min_m`` (needs >= 2 craters)."""
    d = np.asarray(diameters_m, float)
    d = d[d >= d_min_m]
    if len(d) < 2:
        raise ValueError(f"diameters_m: need >= 2 craters above d_min_m={d_min_m}, got {len(d)}")
    exponent = len(d) / np.log(d / d_min_m).sum()  # cumulative slope is -exponent
    density = len(d) / area_km2 * d_min_m ** exponent
    return PowerLaw(-exponent, exponent / np.sqrt(len(d)), density, float(d_min_m), len(d))


def rollover_diameter(diameters_m: np.ndarray) -> float:
    """Lower edge of the most populated sqrt(2) bin: where the counted SFD stops rising (completeness)."""
    d = np.asarray(diameters_m, float)
    if len(d) == 0:
        raise ValueError("diameters_m: empty")
    edges = sqrt2_bins(d.min(), d.max() * 1.0001)
    counts, _ = np.histogram(d, bins=edges)
    return float(edges[int(np.argmax(counts))])
