"""Simple-crater morphology and time-ordered stamping of craters and boulders into a height field.

A crater is a radial profile z(rho) in units of its diameter, rho = r / R (R = D / 2):
a parabolic bowl (with a flat floor for larger craters) down to ``rim - depth`` at the centre, a raised rim
of height ``rim`` at rho = 1 and an ejecta blanket falling off as rho^-3 out to ``RHO_MAX``. Degradation
rounds the rim and shallows the bowl. Stamping follows the "inheritance" model of landscape-evolution codes:
inside the cavity the older topography is replaced, outside it the ejecta is added on top, so younger craters
superpose on older ones. After stamping, :func:`overprint` and :func:`apparent_state` read each crater's apparent
state (depth, crest diameter, obliteration) for the truth table, since what a mapper can see is what is left.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.spatial import cKDTree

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


@dataclass(frozen=True)
class ApparentConfig:
    """How the truth table's apparent (as-rendered) state of each crater is read from the final height field.

    Profiles are azimuthal means of ``n_rays`` rays (a full circle cancels any regional tilt; at the grid edge
    the rays on the grid, at least ``min_valid_rays`` of them), sampled at ``n_floor_samples`` radii over
    [0, floor_radius] and ``n_crest_samples`` over ``crest_window`` (radii). The apparent floor is the
    profile's minimum within ``floor_radius``, the apparent crest its maximum in ``crest_window``
    (parabolic sub-sample on the fine crest grid; isolated craters measure within 1 % of their formed depth
    and diameter).
    Overprint: ``n_rim_points`` points on the formed rim; a point is destroyed when it lies inside the rim of
    a younger crater at least ``destroyer_min_ratio`` x as large. A crater is obliterated when at least
    ``obliterated_rim_fraction`` of its rim is destroyed or its centre lies inside the rim of a younger crater
    at least as large.
    """

    n_rays: int = 16
    min_valid_rays: float = 0.5
    floor_radius: float = 0.3
    n_floor_samples: int = 7
    crest_window: tuple[float, float] = (0.7, 1.4)
    n_crest_samples: int = 71
    n_rim_points: int = 16
    destroyer_min_ratio: float = 0.5
    obliterated_rim_fraction: float = 0.5


@dataclass(frozen=True)
class ApparentState:
    """Per-crater apparent state, arrays of shape (k,).

    depth: crest-to-floor depth of the azimuthal-mean profile (height units; NaN where the profile leaves the grid).
    diameter_px: twice the crest radius of that profile (pixels; NaN likewise).
    rim_overprint_fraction: share of the formed rim inside younger craters (see :class:`ApparentConfig`).
    obliterated: True when the crater's rim or centre was destroyed by younger craters.
    """

    depth: np.ndarray
    diameter_px: np.ndarray
    rim_overprint_fraction: np.ndarray
    obliterated: np.ndarray


def apparent_profiles(height: np.ndarray, col: np.ndarray, row: np.ndarray, diameter_px: np.ndarray,
                      rho: np.ndarray, config: ApparentConfig = ApparentConfig()) -> np.ndarray:
    """Azimuthal-mean height profiles (k, rho.size) at radii ``rho`` (crater radii) around circles (pixel
    centres, diameters in pixels); bilinear (``cv2.remap``); a radius with fewer than ``min_valid_rays`` of
    its rays on the grid is NaN."""
    theta = np.linspace(0.0, 2.0 * np.pi, config.n_rays, endpoint=False)
    radius = 0.5 * np.asarray(diameter_px, float)
    out = np.full((radius.size, rho.size), np.nan, np.float32)
    chunk = max(1, 30000 // config.n_rays)       # cv2.remap maps stay below 32767 rows
    src = np.ascontiguousarray(height, np.float32)
    for s in range(0, radius.size, chunk):
        sl = slice(s, s + chunk)
        r = radius[sl, None, None] * rho[None, None, :]
        map_x = (np.asarray(col)[sl, None, None] + r * np.cos(theta)[None, :, None]).astype(np.float32)
        map_y = (np.asarray(row)[sl, None, None] + r * np.sin(theta)[None, :, None]).astype(np.float32)
        sampled = cv2.remap(src, map_x.reshape(-1, rho.size), map_y.reshape(-1, rho.size), cv2.INTER_LINEAR,
                            borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
        rays = sampled.reshape(-1, config.n_rays, rho.size)
        n_valid = np.isfinite(rays).sum(axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.nansum(rays, axis=1) / n_valid
        out[sl] = np.where(n_valid >= config.min_valid_rays * config.n_rays, mean, np.nan)
    return out


def overprint(x: np.ndarray, y: np.ndarray, diameter: np.ndarray,
              config: ApparentConfig = ApparentConfig()) -> tuple[np.ndarray, np.ndarray]:
    """Rim-overprint fraction and centre-destroyed flag of each crater by the craters after it (craters in
    formation order, oldest first; centres and diameters in one length unit, e.g. metres)."""
    x, y, diameter = (np.asarray(a, float) for a in (x, y, diameter))
    n = x.size
    radius = 0.5 * diameter
    theta = np.linspace(0.0, 2.0 * np.pi, config.n_rim_points, endpoint=False)
    rim = np.stack([(x[:, None] + radius[:, None] * np.cos(theta)).ravel(),
                    (y[:, None] + radius[:, None] * np.sin(theta)).ravel()], axis=1)
    centres = np.column_stack([x, y])
    destroyed_rim = np.zeros(rim.shape[0], bool)
    centre_destroyed = np.zeros(n, bool)
    if n == 0:
        return np.zeros(0), centre_destroyed
    for points, per_crater, min_ratio, hit in ((rim, config.n_rim_points, config.destroyer_min_ratio, destroyed_rim),
                                               (centres, 1, 1.0, centre_destroyed)):
        near = cKDTree(points).query_ball_point(centres, radius, return_sorted=False)
        counts = np.fromiter((len(v) for v in near), int, n)
        if not counts.sum():
            continue
        point = np.concatenate([np.asarray(v, int) for v in near if len(v)])
        destroyer = np.repeat(np.arange(n), counts)
        victim = point // per_crater
        later_and_large = (destroyer > victim) & (diameter[destroyer] >= min_ratio * diameter[victim])
        hit[point[later_and_large]] = True
    fraction = destroyed_rim.reshape(n, config.n_rim_points).mean(axis=1)
    return fraction, centre_destroyed


def apparent_state(height: np.ndarray, col: np.ndarray, row: np.ndarray, diameter_px: np.ndarray,
                   rim_overprint_fraction: np.ndarray, centre_destroyed: np.ndarray,
                   config: ApparentConfig = ApparentConfig()) -> ApparentState:
    """Apparent depth and crest diameter measured on the final ``height`` (pixel centres and diameters in
    pixels), combined with the overprint result of :func:`overprint` into the obliteration flag."""
    floor_rho = np.linspace(0.0, config.floor_radius, config.n_floor_samples)
    rho = np.linspace(*config.crest_window, config.n_crest_samples)
    floor_profiles = apparent_profiles(height, col, row, diameter_px, floor_rho, config)
    profiles = apparent_profiles(height, col, row, diameter_px, rho, config)
    complete = np.isfinite(profiles).all(axis=1) & np.isfinite(floor_profiles).all(axis=1)
    filled = np.where(np.isfinite(profiles), profiles, -np.inf)
    peak = np.argmax(filled, axis=1)
    ip = np.clip(peak, 1, rho.size - 2)
    take = lambda off: np.take_along_axis(filled, (ip + off)[:, None], axis=1)[:, 0]  # noqa: E731
    left, mid, right = take(-1), take(0), take(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        denom = left - 2.0 * mid + right
        offset = np.where(complete & (denom < 0), 0.5 * (left - right) / denom, 0.0)
    crest_rho = rho[0] + (ip + np.clip(offset, -0.5, 0.5)) * (rho[1] - rho[0])
    floor = np.where(complete, floor_profiles.min(axis=1), np.nan)
    depth = np.where(complete, mid - floor, np.nan)
    diameter = np.where(complete, crest_rho * np.asarray(diameter_px, float), np.nan)
    obliterated = (np.asarray(rim_overprint_fraction) >= config.obliterated_rim_fraction) | np.asarray(centre_destroyed)
    return ApparentState(depth=depth, diameter_px=diameter, rim_overprint_fraction=np.asarray(rim_overprint_fraction),
                         obliterated=obliterated)
