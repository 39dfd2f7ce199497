"""Simple-crater morphology and time-ordered stamping of craters and boulders into a height field.

A crater is a radial profile z(rho) in units of its diameter, rho = r / R (R = D / 2):
a parabolic bowl (with a flat floor for larger craters) down to ``rim - depth`` at the centre, a raised rim
of height ``rim`` at rho = 1 and an ejecta blanket falling off as rho^-3 out to ``RHO_MAX``. Degradation
rounds the rim and shallows the bowl. Stamping follows the "inheritance" model of landscape-evolution codes:
inside the cavity the older topography is replaced, outside it the ejecta is added on top, so younger craters
superpose on older ones.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import gaussian_filter1d

RHO_MAX = 3.0          # ejecta extent in crater radii
_N_RHO = 2049          # samples of the radial profile tables (looked up by nearest sample)
_N_DEGRADATION = 24    # quantisation levels of the profile shape by degradation
_N_FLOOR = 8           # quantisation levels of the flat-floor fraction


@dataclass(frozen=True)
class Morphology:
    """Shape parameters of simple craters (ratios to the diameter D)."""

    depth_fresh: float = 0.20          # rim-to-floor depth / D of a fresh crater
    depth_degraded: float = 0.05       # rim-to-floor depth / D of a fully degraded crater
    rim_fresh: float = 0.04            # rim height above the pre-impact surface / D, fresh
    rim_degraded: float = 0.008        # same, fully degraded
    floor_min_diameter_m: float = 40.0  # craters above this get a flat floor (regolith layering)
    floor_max_fraction: float = 0.4    # largest flat-floor radius / R
    rim_width_fresh: float = 0.04      # Gaussian rounding of the rim (in radii), fresh
    rim_width_degraded: float = 0.35   # same, fully degraded
    albedo_boost: float = 0.35         # relative brightening of fresh interiors and ejecta

    def __post_init__(self) -> None:
        if not 0 < self.depth_degraded <= self.depth_fresh < 1:
            raise ValueError("Morphology: need 0 < depth_degraded <= depth_fresh < 1")
        if not (0 <= self.rim_degraded < self.depth_degraded and 0 <= self.rim_fresh < self.depth_fresh):
            raise ValueError("Morphology: rim heights must be >= 0 and below the depths")
        if not 0 <= self.floor_max_fraction < 0.9:
            raise ValueError("Morphology.floor_max_fraction must be in [0, 0.9)")

    def depth_ratio(self, degradation: np.ndarray) -> np.ndarray:
        """Rim-to-floor depth / D for degradation in [0, 1]."""
        return self.depth_fresh + (self.depth_degraded - self.depth_fresh) * degradation

    def rim_ratio(self, degradation: np.ndarray) -> np.ndarray:
        """Rim height / D for degradation in [0, 1]."""
        return self.rim_fresh + (self.rim_degraded - self.rim_fresh) * degradation

    def floor_fraction(self, diameter_m: np.ndarray) -> np.ndarray:
        """Flat-floor radius / R: 0 below ``floor_min_diameter_m``, growing to the maximum at 4x that size."""
        d0 = self.floor_min_diameter_m
        return self.floor_max_fraction * np.clip((np.asarray(diameter_m) - d0) / (3.0 * d0), 0.0, 1.0)


class ProfileBank:
    """Pre-computed normalised radial profiles indexed by (degradation level, floor level).

    Each table holds a positive part (rim and ejecta, max 1) and a negative part (cavity, min -1) so that any
    rim height and depth can be applied exactly: z / D = rim * pos(rho) + (depth - rim) * neg(rho).
    """

    def __init__(self, morphology: Morphology):
        self.morphology = morphology
        self.rho = np.linspace(0.0, RHO_MAX, _N_RHO)
        self.pos = np.empty((_N_DEGRADATION, _N_FLOOR, _N_RHO))
        self.neg = np.empty_like(self.pos)
        for i, deg in enumerate(np.linspace(0.0, 1.0, _N_DEGRADATION)):
            for j, floor in enumerate(np.linspace(0.0, max(morphology.floor_max_fraction, 1e-6), _N_FLOOR)):
                self.pos[i, j], self.neg[i, j] = self._shape(deg, floor)
        # older topography is replaced inside the cavity and kept outside the rim
        self.inheritance = (0.5 * (1.0 + np.cos(np.pi * np.clip((self.rho - 0.8) / 0.35, 0.0, 1.0)))
                            ).astype(np.float32)
        ejecta = np.clip(self.rho, 1.0, None) ** -2.5 * _taper(self.rho)
        self.brightening = np.where(self.rho < 1.0, 1.0, ejecta).astype(np.float32)

    def _shape(self, degradation: float, floor: float) -> tuple[np.ndarray, np.ndarray]:
        m = self.morphology
        rho = self.rho
        rim = float(m.rim_ratio(np.asarray(degradation)))
        z_floor = rim - float(m.depth_ratio(np.asarray(degradation)))
        s = np.clip((rho - floor) / (1.0 - floor), 0.0, 1.0)
        inside = z_floor + (rim - z_floor) * s ** 2
        outside = rim * np.clip(rho, 1.0, None) ** -3 * _taper(rho)
        z = np.where(rho <= 1.0, inside, outside)
        width = m.rim_width_fresh + (m.rim_width_degraded - m.rim_width_fresh) * degradation
        z = gaussian_filter1d(z, sigma=width / (rho[1] - rho[0]), mode="mirror")
        z = np.interp(rho * rho[np.argmax(z)], rho, z)    # keep the rim crest at rho = 1 (D is crest to crest)
        pos, neg = np.clip(z, 0.0, None), np.clip(z, None, 0.0)
        return pos / pos.max(), neg / -neg.min()

    def index(self, degradation: float, floor_fraction: float) -> tuple[int, int]:
        """Nearest table indices for a crater."""
        i = int(round(degradation * (_N_DEGRADATION - 1)))
        span = max(self.morphology.floor_max_fraction, 1e-6)
        j = int(round(min(floor_fraction / span, 1.0) * (_N_FLOOR - 1)))
        return i, j


def _taper(rho: np.ndarray) -> np.ndarray:
    """Smooth fall to zero of the ejecta between rho = 1 and RHO_MAX."""
    t = np.clip((rho - 1.0) / (RHO_MAX - 1.0), 0.0, 1.0)
    return (1.0 - t * t) ** 2


def _window(shape: tuple[int, int], col: float, row: float, radius_px: float
            ) -> tuple[slice, slice, np.ndarray] | None:
    """Pixel window of a disc and the distance (px) of its pixels to the centre; None when off-grid."""
    h, w = shape
    r0, r1 = max(0, int(np.floor(row - radius_px))), min(h, int(np.ceil(row + radius_px)) + 1)
    c0, c1 = max(0, int(np.floor(col - radius_px))), min(w, int(np.ceil(col + radius_px)) + 1)
    if r0 >= r1 or c0 >= c1:
        return None
    dy = (np.arange(r0, r1, dtype=np.float32) - np.float32(row))[:, None]
    dx = (np.arange(c0, c1, dtype=np.float32) - np.float32(col))[None, :]
    return slice(r0, r1), slice(c0, c1), np.sqrt(dx * dx + dy * dy)


def stamp_crater(height: np.ndarray, albedo: np.ndarray, bank: ProfileBank, col: float, row: float,
                 diameter_px: float, depth: float, rim: float, degradation: float,
                 floor_fraction: float, albedo_boost: float) -> None:
    """Superpose one crater in place: centre and diameter in pixels, ``depth`` (rim-to-floor) and ``rim`` in the
    units of ``height`` (metres). Prefer ``sim.terrain.add_crater``, which also records the truth row."""
    radius = 0.5 * diameter_px
    win = _window(height.shape, col, row, RHO_MAX * radius)
    if win is None:
        return
    rows, cols, dist = win
    # nearest-sample lookup in the uniform rho tables (much faster than np.interp, error < 0.1 % of R)
    idx = np.minimum((dist * np.float32((_N_RHO - 1) / (RHO_MAX * radius)) + np.float32(0.5)).astype(np.int32),
                     _N_RHO - 1)
    i, j = bank.index(degradation, floor_fraction)
    profile = (rim * bank.pos[i, j] + (depth - rim) * bank.neg[i, j]).astype(np.float32)
    z = profile[idx]
    keep = bank.inheritance[idx]
    patch = height[rows, cols]
    cavity = idx < (_N_RHO - 1) / RHO_MAX
    reference = float(patch[cavity].mean()) if cavity.any() else float(patch.mean())
    height[rows, cols] = patch + z - keep * (patch - np.float32(reference))
    if albedo_boost > 0:
        weight = bank.brightening[idx]
        a = albedo[rows, cols]
        albedo[rows, cols] = a + weight * (np.float32(1.0 + albedo_boost) - a)


def stamp_boulder(height: np.ndarray, col: float, row: float, diameter_px: float, height_m: float) -> None:
    """Add one half-ellipsoid boulder in place: centre and diameter in pixels, ``height_m`` in height units."""
    radius = 0.5 * diameter_px
    win = _window(height.shape, col, row, radius)
    if win is None:
        return
    rows, cols, dist = win
    bump = np.sqrt(np.clip(1.0 - (dist / np.float32(radius)) ** 2, 0.0, None))
    height[rows, cols] += np.float32(height_m) * bump
