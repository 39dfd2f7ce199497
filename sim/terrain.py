"""Synthetic lunar terrain: a cratered, rough height field with its crater truth table.

Map frame: metres, x east, y north, origin at the site centre; rasters have row 0 at the north edge and
``transform = from_origin(x_west_m, y_north_m, res_m, res_m)``.
"""
from __future__ import annotations

import functools
import logging
import time
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from affine import Affine
from rasterio.transform import from_origin
from scipy.ndimage import map_coordinates
from tqdm import tqdm

from sim.craters import (RHO_MAX, ApparentConfig, Morphology, ProfileBank, apparent_state, overprint, stamp_boulder,
                         stamp_crater)
from sim.fractal import fbm_field
from sim.sfd import SizeFrequency

log = logging.getLogger(__name__)

#: formed-crater columns (the crater as stamped) and, after them, :data:`APPARENT_COLUMNS`
FORMED_COLUMNS = ["crater_id", "x_m", "y_m", "diameter_m", "depth_m", "rim_height_m", "degradation", "age"]
#: the crater's state on the final height field, after younger craters, boulders and roughness overprinted it
#: (``sim.craters.ApparentConfig``): apparent_depth_m = crest-to-floor depth of the azimuthal-mean profile (m),
#: apparent_diameter_m = its crest-to-crest diameter (m), rim_overprint_fraction = share of the formed rim inside
#: younger craters at least half as large, obliterated = rim mostly destroyed or centre inside a younger crater at
#: least as large. Apparent depth and diameter are NaN where the profile leaves the grid.
APPARENT_COLUMNS = ["apparent_depth_m", "apparent_diameter_m", "rim_overprint_fraction", "obliterated"]
CRATER_COLUMNS = FORMED_COLUMNS + APPARENT_COLUMNS
BOULDER_COLUMNS = ["x_m", "y_m", "diameter_m", "height_m"]
_BYTES_PER_PIXEL = 40  # peak working memory of make_terrain per pixel (height, albedo, FFT buffers)


@dataclass(frozen=True)
class TerrainConfig:
    """Parameters of a synthetic site (lengths in metres, angles in degrees)."""

    size_m: float = 1000.0              # side of the square site
    res_m: float = 0.2                  # pixel size
    sfd: SizeFrequency = field(default_factory=SizeFrequency)  # crater density N(>D) per km^2
    morphology: Morphology = field(default_factory=Morphology)
    crater_min_px: float = 5.0          # smallest crater drawn, in pixels
    crater_max_m: float | None = None   # largest crater; default: 0.4 * size_m
    degradation_gamma: float = 0.35     # degradation = age ** gamma (age uniform in [0, 1], 1 = oldest)
    roughness_m: float = 0.10           # Allan deviation of the background at a 1 m lag (real tiles: 0.05-0.12)
    roughness_post_fraction: float = 0.6  # share of the roughness laid after the craters (regolith on crater walls)
    hurst: float = 0.75                 # Hurst exponent of the background roughness
    roughness_corner_m: float = 300.0   # wavelength above which the roughness spectrum flattens
    albedo_variation: float = 0.10      # relative RMS of the large-scale albedo field
    boulder_density_per_km2: float = 200.0  # background boulders with D > 1 m per km^2
    boulder_slope: float = 3.0          # cumulative size-frequency slope of boulders
    boulder_crater_min_m: float = 20.0  # fresh craters above this shed boulders on their rims
    boulders_per_crater: float = 30.0   # boulders > boulder_min_m around a fresh crater of 20 m (scales with D^2)
    boulder_min_m: float | None = None  # smallest boulder drawn; default: max(2 * res_m, 0.3)
    slope_deg: float = 0.0              # optional regional slope
    slope_azimuth_deg: float = 0.0      # direction the surface rises towards, clockwise from north
    max_memory_gb: float = 12.0         # refuse sites whose working memory would exceed this
    apparent: ApparentConfig = field(default_factory=ApparentConfig)  # how the truth's apparent columns are read

    def __post_init__(self) -> None:
        if not (np.isfinite(self.size_m) and self.size_m > 0):
            raise ValueError(f"size_m must be a positive number of metres, got {self.size_m}")
        if not (np.isfinite(self.res_m) and self.res_m > 0):
            raise ValueError(f"res_m must be a positive number of metres, got {self.res_m}")
        if self.size_m / self.res_m < 16:
            raise ValueError(f"size_m / res_m must give at least 16 pixels, got {self.size_m / self.res_m:.1f}")
        gb = self.shape[0] * self.shape[1] * _BYTES_PER_PIXEL / 1e9
        if gb > self.max_memory_gb:
            raise ValueError(f"size_m={self.size_m}, res_m={self.res_m}: {self.shape[0]}x{self.shape[1]} px needs "
                             f"~{gb:.0f} GB, over max_memory_gb={self.max_memory_gb}")
        if self.crater_min_px < 2:
            raise ValueError(f"crater_min_px must be >= 2, got {self.crater_min_px}")
        if self.crater_max_m is not None and self.crater_max_m <= self.crater_min_px * self.res_m:
            raise ValueError(f"crater_max_m={self.crater_max_m} must exceed the smallest crater "
                             f"({self.crater_min_px * self.res_m} m)")
        if not 0 < self.hurst < 1:
            raise ValueError(f"hurst must be in (0, 1), got {self.hurst}")
        if not 0 <= self.roughness_post_fraction <= 1:
            raise ValueError(f"roughness_post_fraction must be in [0, 1], got {self.roughness_post_fraction}")
        if not 0 <= self.slope_deg < 45:
            raise ValueError(f"slope_deg must be in [0, 45), got {self.slope_deg}")
        for name in ("roughness_m", "albedo_variation", "boulder_density_per_km2", "boulders_per_crater",
                     "degradation_gamma", "roughness_corner_m", "boulder_slope"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")

    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols) of the height field."""
        n = int(round(self.size_m / self.res_m))
        return n, n

    @property
    def crater_range_m(self) -> tuple[float, float]:
        """(smallest, largest) crater diameter drawn, metres."""
        d_max = self.crater_max_m if self.crater_max_m is not None else 0.4 * self.size_m
        return self.crater_min_px * self.res_m, d_max


@dataclass
class Terrain:
    """A synthetic site: height (m, row 0 = north), albedo factor (mean ~1) and truth tables."""

    height: np.ndarray          # (H, W) float32 metres above the datum
    albedo: np.ndarray          # (H, W) float32 multiplicative albedo (fresh ejecta > 1)
    res_m: float
    x_west_m: float
    y_north_m: float
    craters: pd.DataFrame       # CRATER_COLUMNS; depth_m is rim-to-floor, rim_height_m above the pre-impact surface
    boulders: pd.DataFrame      # BOULDER_COLUMNS
    config: TerrainConfig
    seed: int

    @property
    def transform(self) -> Affine:
        """Affine pixel -> map transform (GDAL convention, pixel corners)."""
        return from_origin(self.x_west_m, self.y_north_m, self.res_m, self.res_m)

    @property
    def bounds_m(self) -> tuple[float, float, float, float]:
        """(xmin, ymin, xmax, ymax) of the grid in the map frame."""
        h, w = self.height.shape
        return self.x_west_m, self.y_north_m - h * self.res_m, self.x_west_m + w * self.res_m, self.y_north_m

    def map_to_pixel(self, x_m: np.ndarray, y_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fractional (col, row) of map points, pixel centres at integers."""
        x, y = np.asarray(x_m), np.asarray(y_m)
        dtype = np.result_type(x, y, np.float32)    # float32 stays float32, anything else float64
        col = (x.astype(dtype) - dtype.type(self.x_west_m)) / dtype.type(self.res_m) - dtype.type(0.5)
        row = (dtype.type(self.y_north_m) - y.astype(dtype)) / dtype.type(self.res_m) - dtype.type(0.5)
        return col, row

    def height_at(self, x_m: np.ndarray | float, y_m: np.ndarray | float) -> np.ndarray:
        """Bilinear height (m) at map points (m); points outside the grid take the nearest edge value."""
        col, row = self.map_to_pixel(x_m, y_m)
        coords = np.stack([np.atleast_1d(row).ravel(), np.atleast_1d(col).ravel()])
        z = map_coordinates(self.height, coords, order=1, mode="nearest")
        return z.reshape(np.shape(x_m)) if np.ndim(x_m) else z[0]


def make_terrain(config: TerrainConfig = TerrainConfig(), seed: int = 0) -> Terrain:
    """Generate a site: fractal background, time-ordered craters from ``config.sfd``, boulders, slope.

    The truth table holds each crater as formed (:data:`FORMED_COLUMNS`) and as it appears on the final height
    field after younger craters overprinted it (:data:`APPARENT_COLUMNS`). Deterministic for (config, seed).
    A 200 m site at 0.5 m/px takes ~0.15 s CPU (0.03 s of it for the apparent state); 1 km at 0.2 m/px ~15 s CPU
    (~4 s apparent state), more wall time on the shared 2-core machine.
    """
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    h_px, w_px = config.shape
    res = config.res_m
    roughness = fbm_field((h_px, w_px), res, config.hurst, config.roughness_corner_m, rng)
    roughness *= np.float32(config.roughness_m)
    height = roughness * np.float32(1.0 - config.roughness_post_fraction)
    albedo = 1.0 + np.float32(config.albedo_variation) * _unit_rms(
        fbm_field((h_px, w_px), res, 0.5, config.roughness_corner_m, rng))
    craters = _sample_craters(config, rng)
    bank = _profile_bank(config.morphology)
    x_west, y_north = -0.5 * w_px * res, 0.5 * h_px * res
    cols = (craters["x_m"].to_numpy() - x_west) / res - 0.5
    rows = (y_north - craters["y_m"].to_numpy()) / res - 0.5
    floors = config.morphology.floor_fraction(craters["diameter_m"].to_numpy())
    boost = config.morphology.albedo_boost * (1.0 - craters["degradation"].to_numpy()) ** 2
    progress = tqdm(craters.itertuples(index=False), total=len(craters), desc="craters", unit="crater",
                    disable=len(craters) < 20000, mininterval=2.0)
    for k, crater in enumerate(progress):
        stamp_crater(height, albedo, bank, cols[k], rows[k], crater.diameter_m / res,
                     crater.depth_m, crater.rim_height_m, crater.degradation, floors[k], boost[k])
    boulders = _sample_boulders(config, craters, rng)
    bc = (boulders["x_m"].to_numpy() - x_west) / res - 0.5
    br = (y_north - boulders["y_m"].to_numpy()) / res - 0.5
    for k, boulder in enumerate(boulders.itertuples(index=False)):
        stamp_boulder(height, bc[k], br[k], boulder.diameter_m / res, boulder.height_m)
    height += roughness * np.float32(config.roughness_post_fraction)
    del roughness
    if config.slope_deg > 0:
        az = np.radians(config.slope_azimuth_deg)
        x = (np.arange(w_px, dtype=np.float32) + 0.5) * res + x_west
        y = y_north - (np.arange(h_px, dtype=np.float32) + 0.5) * res
        height += np.float32(np.tan(np.radians(config.slope_deg))) * (
            np.float32(np.sin(az)) * x[None, :] + np.float32(np.cos(az)) * y[:, None])
    in_site = ((craters.x_m.abs() <= 0.5 * config.size_m) & (craters.y_m.abs() <= 0.5 * config.size_m)).to_numpy()
    inside = _with_apparent_state(craters, height, res, x_west, y_north, config.apparent, in_site)
    log.info("terrain %dx%d px at %.2f m: %d craters (%d centred inside), %d boulders in %.1f s",
             h_px, w_px, res, len(craters), len(inside), len(boulders), time.perf_counter() - t0)
    return Terrain(height=height, albedo=albedo.astype(np.float32), res_m=res, x_west_m=x_west, y_north_m=y_north,
                   craters=inside, boulders=boulders, config=config, seed=seed)


def add_crater(terrain: Terrain, x_m: float, y_m: float, diameter_m: float, degradation: float = 0.0) -> int:
    """Superpose one youngest crater centred at map (x_m, y_m) in place; returns its crater_id.

    Depth and rim follow ``terrain.config.morphology`` for ``degradation`` in [0, 1]; the truth table gains a row,
    and the apparent state of the craters it can reach is measured again.
    """
    if not diameter_m > 2 * terrain.res_m:
        raise ValueError(f"diameter_m must exceed two pixels ({2 * terrain.res_m} m), got {diameter_m}")
    if not 0.0 <= degradation <= 1.0:
        raise ValueError(f"degradation must be in [0, 1], got {degradation}")
    m = terrain.config.morphology
    bank = _profile_bank(m)
    depth, rim = float(m.depth_ratio(degradation)) * diameter_m, float(m.rim_ratio(degradation)) * diameter_m
    col, row = terrain.map_to_pixel(x_m, y_m)
    stamp_crater(terrain.height, terrain.albedo, bank, float(col), float(row), diameter_m / terrain.res_m, depth,
                 rim, degradation, float(m.floor_fraction(diameter_m)), m.albedo_boost * (1.0 - degradation) ** 2)
    crater_id = int(terrain.craters.crater_id.max()) + 1 if len(terrain.craters) else 0
    row_df = pd.DataFrame([{"crater_id": crater_id, "x_m": x_m, "y_m": y_m, "diameter_m": diameter_m,
                            "depth_m": depth, "rim_height_m": rim, "degradation": degradation, "age": 0.0}])
    craters = pd.concat([terrain.craters[FORMED_COLUMNS], row_df], ignore_index=True)
    updated = _with_apparent_state(craters, terrain.height, terrain.res_m, terrain.x_west_m, terrain.y_north_m,
                                   terrain.config.apparent, np.ones(len(craters), bool))
    # only craters the new one can reach change; the others keep their state (measured with all site craters)
    reach = np.hypot(craters.x_m - x_m, craters.y_m - y_m) < 0.5 * RHO_MAX * (diameter_m + craters.diameter_m)
    old = terrain.craters.reindex(columns=CRATER_COLUMNS)
    terrain.craters = pd.concat([old, updated.iloc[[-1]]], ignore_index=True)
    terrain.craters.loc[reach.to_numpy(), APPARENT_COLUMNS] = updated.loc[reach.to_numpy(), APPARENT_COLUMNS]
    return crater_id


def _with_apparent_state(craters: pd.DataFrame, height: np.ndarray, res_m: float, x_west_m: float,
                         y_north_m: float, config: ApparentConfig, keep: np.ndarray) -> pd.DataFrame:
    """The ``keep`` rows of ``craters`` (formed columns, oldest first, all that can overprint) with the apparent
    columns measured on the final ``height``."""
    fraction, centre_destroyed = overprint(craters.x_m.to_numpy(), craters.y_m.to_numpy(),
                                           craters.diameter_m.to_numpy(), config)
    out = craters[keep].reset_index(drop=True)
    col = (out.x_m.to_numpy() - x_west_m) / res_m - 0.5
    row = (y_north_m - out.y_m.to_numpy()) / res_m - 0.5
    state = apparent_state(height, col, row, out.diameter_m.to_numpy() / res_m, fraction[keep],
                           centre_destroyed[keep], config)
    out["apparent_depth_m"] = state.depth
    out["apparent_diameter_m"] = state.diameter_px * res_m
    out["rim_overprint_fraction"] = state.rim_overprint_fraction
    out["obliterated"] = state.obliterated
    return out[CRATER_COLUMNS]


@functools.lru_cache(maxsize=4)
def _profile_bank(morphology: Morphology) -> ProfileBank:
    return ProfileBank(morphology)


def _unit_rms(field_: np.ndarray) -> np.ndarray:
    return field_ / np.float32(max(float(field_.std()), 1e-12))


def _sample_craters(config: TerrainConfig, rng: np.random.Generator) -> pd.DataFrame:
    """Craters whose ejecta reaches the grid, oldest first, with morphology drawn from their age."""
    d_min, d_max = config.crater_range_m
    half = 0.5 * config.size_m
    reach_max = 0.5 * RHO_MAX * d_max
    area_km2 = (2.0 * (half + reach_max)) ** 2 / 1e6
    diameter = config.sfd.sample(area_km2, d_min, d_max, rng)
    x = rng.uniform(-half - reach_max, half + reach_max, diameter.size)
    y = rng.uniform(-half - reach_max, half + reach_max, diameter.size)
    reach = 0.5 * RHO_MAX * diameter
    keep = (np.abs(x) < half + reach) & (np.abs(y) < half + reach)
    diameter, x, y = diameter[keep], x[keep], y[keep]
    age = rng.uniform(0.0, 1.0, diameter.size)
    order = np.argsort(-age, kind="stable")                 # oldest first
    diameter, x, y, age = diameter[order], x[order], y[order], age[order]
    degradation = age ** config.degradation_gamma
    m = config.morphology
    return pd.DataFrame({
        "crater_id": np.arange(diameter.size, dtype=np.int64),
        "x_m": x, "y_m": y, "diameter_m": diameter,
        "depth_m": m.depth_ratio(degradation) * diameter,
        "rim_height_m": m.rim_ratio(degradation) * diameter,
        "degradation": degradation, "age": age,
    })[FORMED_COLUMNS]


def _sample_boulders(config: TerrainConfig, craters: pd.DataFrame, rng: np.random.Generator) -> pd.DataFrame:
    """Background boulders plus ejecta blocks around fresh craters larger than ``boulder_crater_min_m``."""
    b_min = config.boulder_min_m if config.boulder_min_m is not None else max(2.0 * config.res_m, 0.3)
    half = 0.5 * config.size_m
    slope = config.boulder_slope
    n_bg = rng.poisson(config.boulder_density_per_km2 * b_min ** -slope * config.size_m ** 2 / 1e6)
    xs, ys = [rng.uniform(-half, half, n_bg)], [rng.uniform(-half, half, n_bg)]
    ds = [b_min * rng.uniform(0.0, 1.0, n_bg) ** (-1.0 / slope)]
    big = craters[craters.diameter_m > config.boulder_crater_min_m]
    for c in big.itertuples(index=False):
        fresh = (1.0 - c.degradation) ** 2
        n = rng.poisson(config.boulders_per_crater * fresh * (c.diameter_m / 20.0) ** 2)
        if n == 0:
            continue
        r = 0.5 * c.diameter_m * (0.85 + rng.exponential(0.35, n))
        theta = rng.uniform(0.0, 2.0 * np.pi, n)
        xs.append(c.x_m + r * np.cos(theta))
        ys.append(c.y_m + r * np.sin(theta))
        ds.append(np.minimum(b_min * rng.uniform(0.0, 1.0, n) ** (-1.0 / slope), 0.05 * c.diameter_m + b_min))
    x, y, d = np.concatenate(xs), np.concatenate(ys), np.concatenate(ds)
    inside = (np.abs(x) < half) & (np.abs(y) < half)
    d = np.minimum(d[inside], 8.0)
    return pd.DataFrame({"x_m": x[inside], "y_m": y[inside], "diameter_m": d,
                         "height_m": d * rng.uniform(0.3, 0.6, d.size)})[BOULDER_COLUMNS]
