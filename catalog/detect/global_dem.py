"""Crater detector for global, km-scale DEMs (LOLA LDEM): dense circle hypotheses, a learned rim scorer, NMS.

Large lunar craters on a 7.6 km/px grid are shallow, degraded and overlap, so scale-space
extrema alone miss a third of them and the rim fit often locks onto a neighbour's rim. This
detector instead

1. proposes many hypotheses: every spatial DoG maximum at every scale (not only the scale
   extrema) plus one rim-fitted circle per maximum (:func:`candidate_circles`);
2. samples each hypothesis as a polar height image (rays x radii out to 2 R, regional plane
   removed, heights in units of the fresh-crater depth for that diameter; :func:`polar_profiles`);
3. scores it with a small rotation-invariant network trained on LDEM_4 0-90 E against Head et
   al. (2010) (``catalog.detect.global_dem_model``; weights ``models/lola_rim_scorer/``);
4. keeps the best-scoring circle of each overlapping group (circle IoU on the ground).

Pixels may be anisotropic: ``x_scale`` (per row) = ground width / ground height of a pixel, as in
:mod:`catalog.detect.classical_dem`. Circles are ``col, row, diameter`` in raster pixels, the
diameter along a column.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import cv2
import numpy as np
import pandas as pd

from catalog.detect.circles import nms_groups
from catalog.detect.classical_dem import (
    DETECTION_COLUMNS,
    SIMPLE_DEPTH_RATIO,
    fill_nodata,
    fresh_depth_ratio,
)
from catalog.detect.grid import MIN_X_SCALE, PixelGrid
from catalog.detect.rim import RimConfig, fit_rims
from catalog.detect.scale_space import ScaleSpaceConfig, depression_candidates, pyramid

if TYPE_CHECKING:
    from catalog.detect.global_dem_model import RimScorer, ScorerEnsemble

LOG = logging.getLogger(__name__)

REPO_ROOT = Path(__file__).resolve().parents[2]
#: weights shipped with the repository (``python -m catalog.detect.global_dem_train`` rebuilds them)
DEFAULT_SCORER_WEIGHTS = REPO_ROOT / "models" / "lola_rim_scorer" / "lola_rim_scorer.pt"
_REMAP_ROWS = 30000


@dataclass(frozen=True)
class PolarConfig:
    """Polar sampling of a circle hypothesis.

    n_rays / n_samples: rays and samples per ray (32 / 24), samples at the centres of equal steps
        from 0 to ``r_outer`` radii (2.0; 36 samples to 3.0 radii raised two-fold recall on 0-90 E,
        but its two-member ensemble lost recall and precision on 90-180 E: docs/benchmarks/lola.md).
    level_radius_px: sampling pyramid level = the coarsest where the radius spans >= this (8).
    """

    n_rays: int = 32
    n_samples: int = 24
    r_outer: float = 2.0
    level_radius_px: float = 8.0

    def radii(self) -> np.ndarray:
        """(n_samples,) sample radii in units of the circle's radius."""
        return (np.arange(self.n_samples) + 0.5) / self.n_samples * self.r_outer


@dataclass(frozen=True)
class GlobalDemConfig:
    """Global-DEM detector parameters (tuned on LDEM_4 0-90 E; 90-180 E and the west held out).

    scale_space: hypothesis search: every spatial DoG maximum (not only scale extrema) with response
        >= 0.002 D and >= 1 noise sigma, diameters 6-300 px (under the 8 px scoring cut, so craters
        just above it survive a slightly small first guess).
    rim: rim fit that adds one refined hypothesis per maximum.
    rim_offset_px: subtracted from every fitted rim radius (0.6; bin-averaged rims peak outside the crest).
    polar: polar sampling of the hypotheses (see :class:`PolarConfig`).
    weights: scorer weights file (None = :data:`DEFAULT_SCORER_WEIGHTS`).
    candidate_min_score: hypotheses scoring below this are dropped before NMS (0.05).
    nms_iou: ground circle IoU above which two hypotheses are one crater (0.2).
    min_confidence: craters scoring below this are dropped (0.55: of the cuts 0.3-0.95 in steps of
        0.05, the one with the highest recall at precision >= 0.82 on 0-90 E scored two-fold, each
        45-degree half by a scorer trained on the other: P 0.825 / R 0.753; the shipped scorer is
        trained on all of 0-90 E; see docs/benchmarks/lola.md).
    """

    scale_space: ScaleSpaceConfig = field(default_factory=lambda: ScaleSpaceConfig(
        d_min_px=6.0, min_response=0.002, noise_sigmas=1.0, scale_extrema_only=False))
    rim: RimConfig = field(default_factory=RimConfig)
    rim_offset_px: float = 0.6
    polar: PolarConfig = field(default_factory=PolarConfig)
    weights: Path | None = None
    candidate_min_score: float = 0.05
    nms_iou: float = 0.2
    min_confidence: float = 0.55


def _row_scale(x_scale: np.ndarray | None, rows: np.ndarray) -> np.ndarray:
    """x_scale interpolated at (fractional) ``rows``; ones for square pixels."""
    if x_scale is None:
        return np.ones_like(rows, dtype=float)
    return np.interp(rows, np.arange(x_scale.size), x_scale)


def candidate_circles(levels: list[np.ndarray], valid: np.ndarray, config: GlobalDemConfig,
                      x_scale: np.ndarray | None, resolution_m: float) -> np.ndarray:
    """Circle hypotheses (k, 3) on the pyramid ``levels`` of a filled height raster (pixel-height units).

    Every spatial DoG maximum at every scale (its own circle) and its rim fit (minus
    ``rim_offset_px``); hypotheses smaller than ``scale_space.d_min_px``, off the raster or whose
    rim reaches rows that are mostly invalid (``valid``) are dropped. (Fitting only the maxima that are also scale extrema is 4x faster but cost 4 points of
    F1 on the 60-90 E validation strip.)
    """
    def relative_fresh_depth(diameter_px: float) -> float:
        return float(fresh_depth_ratio(diameter_px * resolution_m) / SIMPLE_DEPTH_RATIO)

    peaks = depression_candidates(levels[0], config.scale_space, x_scale=x_scale, valid=valid,
                                  threshold_scale=relative_fresh_depth)[:, :3]
    fit = fit_rims(levels, peaks, config.rim, x_scale=x_scale)
    fitted = np.column_stack([fit.col, fit.row, fit.diameter_px - 2.0 * config.rim_offset_px])[fit.ok]
    circles = np.concatenate([peaks, fitted])
    rows, cols = levels[0].shape
    inside = ((circles[:, 0] >= 0) & (circles[:, 0] <= cols - 1) & (circles[:, 1] >= 0) & (circles[:, 1] <= rows - 1)
              & (circles[:, 2] >= config.scale_space.d_min_px))
    circles = circles[inside]
    # rims must not reach rows that are mostly no-data (e.g. blanked polar rows): the fill makes false steps
    bad_rows = np.concatenate([[0], np.cumsum(valid.mean(axis=1) < 0.5)])
    top = np.clip(np.floor(circles[:, 1] - circles[:, 2] / 2.0), 0, rows - 1).astype(int)
    bottom = np.clip(np.ceil(circles[:, 1] + circles[:, 2] / 2.0), 0, rows - 1).astype(int)
    return circles[bad_rows[bottom + 1] == bad_rows[top]]


def polar_profiles(levels: list[np.ndarray], circles: np.ndarray, resolution_m: float,
                   x_scale: np.ndarray | None = None, config: PolarConfig = PolarConfig()) -> np.ndarray:
    """Normalised polar height images (k, n_rays, n_samples) of circle hypotheses.

    Heights (pixel-height units) are sampled on rays that are circular on the ground, the
    least-squares plane of each image is removed, the median of the outer half (1-2 radii by
    default) is the zero, and heights are divided by the fresh-crater depth of that diameter
    (:func:`fresh_depth_ratio` x D), so a fresh bowl is about -1 at its centre whatever its size.
    """
    circles = np.asarray(circles, float).reshape(-1, 3)
    k = circles.shape[0]
    theta = np.linspace(0.0, 2.0 * np.pi, config.n_rays, endpoint=False)
    frac = config.radii()
    dx = (np.cos(theta)[:, None] * frac[None, :]).astype(np.float32)   # (n_rays, n_samples) radii, east
    dy = (-np.sin(theta)[:, None] * frac[None, :]).astype(np.float32)  # south (rows grow southwards)
    radius = circles[:, 2] / 2.0
    level = np.clip(np.floor(np.log2(np.maximum(radius, 1e-6) / config.level_radius_px)), 0, len(levels) - 1)
    level = level.astype(int)
    xs = _row_scale(x_scale, circles[:, 1])
    out = np.empty((k, config.n_rays, config.n_samples), np.float32)
    for lv in np.unique(level):
        idx = np.flatnonzero(level == lv)
        scale = 2.0 ** lv
        r_col = (radius[idx] / xs[idx] / scale).astype(np.float32)[:, None, None]
        r_row = (radius[idx] / scale).astype(np.float32)[:, None, None]
        map_x = (circles[idx, 0, None, None] / scale).astype(np.float32) + r_col * dx
        map_y = (circles[idx, 1, None, None] / scale).astype(np.float32) + r_row * dy
        map_x, map_y = map_x.reshape(-1, config.n_samples), map_y.reshape(-1, config.n_samples)
        sampled = np.concatenate([  # cv2.remap maps must stay below 32767 rows
            cv2.remap(levels[lv], map_x[i:i + _REMAP_ROWS], map_y[i:i + _REMAP_ROWS], cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_REFLECT) for i in range(0, map_x.shape[0], _REMAP_ROWS)])
        out[idx] = sampled.reshape(idx.size, config.n_rays, config.n_samples)
    # least-squares plane: on full-circle rays dx, dy and the constant are orthogonal, so each
    # slope is a projection
    out -= np.einsum("krs,rs->k", out, dx)[:, None, None] / np.sum(dx * dx) * dx
    out -= np.einsum("krs,rs->k", out, dy)[:, None, None] / np.sum(dy * dy) * dy
    zero = np.median(out[:, :, config.n_samples // 2:].reshape(k, -1), axis=1)
    unit = (circles[:, 2] * fresh_depth_ratio(circles[:, 2] * resolution_m)).astype(np.float32)
    out -= zero[:, None, None]
    out /= unit[:, None, None]
    return out


def prepare_global_height(dem_m: np.ndarray, grid: PixelGrid, pad_fraction: float = 0.125
                          ) -> tuple[np.ndarray, np.ndarray | None, int]:
    """A global DEM (metres) as the detection pipeline hands it to the detector: heights in pixel
    units, rows too anisotropic to search blanked (NaN), ``pad`` columns of wrap-around on each side.

    Returns ``(height_px, x_scale, pad)``; columns of detections on it are ``pad`` too large.
    """
    height = np.asarray(dem_m, np.float32) / np.float32(grid.resolution_m)
    x_scale = None
    if grid.x_scale is not None:
        height[~grid.searchable_rows()] = np.nan
        x_scale = np.maximum(grid.x_scale, MIN_X_SCALE)
    pad = round(pad_fraction * height.shape[1]) if grid.wraps else 0
    return np.pad(height, ((0, 0), (pad, pad)), mode="wrap"), x_scale, pad


def _ground_circles(circles: np.ndarray, x_scale: np.ndarray | None) -> np.ndarray:
    """Circles with the column scaled to ground pixels (locally; for IoU between neighbours)."""
    return np.column_stack([circles[:, 0] * _row_scale(x_scale, circles[:, 1]), circles[:, 1], circles[:, 2]])


def _require_resolution(resolution_m: float | None) -> None:
    if resolution_m is None or not resolution_m > 0:
        raise ValueError(f"resolution_m: the global-DEM detector needs the ground resolution, got {resolution_m}")


def circle_hypotheses(height_px: np.ndarray, config: GlobalDemConfig = GlobalDemConfig(),
                      x_scale: np.ndarray | None = None, source: str = "dem",
                      resolution_m: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Circle hypotheses (k, 3: col, row, D raster px) on a height raster in pixel units and their polar
    images (:func:`polar_profiles`); ``resolution_m`` (ground metres per pixel height) is required."""
    _require_resolution(resolution_m)
    filled, valid = fill_nodata(height_px, source)
    levels = pyramid(filled, 12)
    circles = candidate_circles(levels, valid, config, x_scale, resolution_m)
    LOG.info("%s: %d circle hypotheses", source, len(circles))
    return circles, polar_profiles(levels, circles, resolution_m, x_scale, config.polar)


def select_craters(circles: np.ndarray, profiles: np.ndarray, score: np.ndarray, resolution_m: float,
                   config: GlobalDemConfig = GlobalDemConfig(), x_scale: np.ndarray | None = None) -> pd.DataFrame:
    """Craters from scored hypotheses (:func:`circle_hypotheses`, scorer probabilities ``score``): NMS at
    ``config.nms_iou`` on the ground, cut ``config.min_confidence``; columns as
    :func:`detect_global_dem_craters`."""
    keep = score >= config.candidate_min_score
    circles, profiles, score = circles[keep], profiles[keep], score[keep]
    ground = _ground_circles(circles, x_scale)
    groups = [g for g in nms_groups(ground, score, config.nms_iou) if score[g[0]] >= config.min_confidence]
    first = np.array([g[0] for g in groups], dtype=int)
    spread = np.array([_weighted_spread(ground[g], score[g]) for g in groups]).reshape(-1, 2)
    best = circles[first]
    unit = best[:, 2] * fresh_depth_ratio(best[:, 2] * resolution_m)
    radial = profiles[first].mean(axis=1) * unit[:, None]  # pixel-height units
    radii = config.polar.radii()
    rim_band = (radii >= 2.0 / 3.0) & (radii < 4.0 / 3.0)
    depth = radial[:, rim_band].max(axis=1) - radial[:, radii < 1.0 / 3.0].min(axis=1)
    return pd.DataFrame({
        "image_col_px": best[:, 0], "image_row_px": best[:, 1], "image_diameter_px": best[:, 2],
        "depth_px": depth, "sigma_xy_px": spread[:, 0], "sigma_diameter_px": spread[:, 1],
        "sigma_depth_px": profiles[first].std(axis=1)[:, rim_band].mean(axis=1) * unit,
        "confidence": score[first],
    }, columns=DETECTION_COLUMNS)


def load_config_scorer(config: GlobalDemConfig) -> RimScorer | ScorerEnsemble:
    """The scorer of ``config.weights`` (default :data:`DEFAULT_SCORER_WEIGHTS`), checked against ``config.polar``."""
    # torch is heavy: import on first use
    from catalog.detect.global_dem_model import load_scorer

    scorer = load_scorer(config.weights or DEFAULT_SCORER_WEIGHTS)
    if (scorer.config.n_rays, scorer.config.n_samples) != (config.polar.n_rays, config.polar.n_samples):
        raise ValueError(f"weights: the scorer takes {scorer.config.n_rays} x {scorer.config.n_samples} polar images, "
                         f"config.polar gives {config.polar.n_rays} x {config.polar.n_samples}")
    return scorer


def detect_global_dem_craters(height_px: np.ndarray, config: GlobalDemConfig = GlobalDemConfig(),
                              x_scale: np.ndarray | None = None, source: str = "dem",
                              resolution_m: float | None = None) -> pd.DataFrame:
    """Detect craters on a km-scale height raster given in pixel units (metres / pixel height in metres).

    ``resolution_m`` (ground metres per pixel height) is required: the scorer works in units of
    the fresh depth of each diameter. Returns :data:`classical_dem.DETECTION_COLUMNS`: centre and
    diameter in raster pixels, rim-to-floor depth and sigmas in pixel units (the sigmas are the
    score-weighted spread of the consistent hypotheses merged into each crater; the pipeline floors
    them), confidence = scorer output.
    """
    _require_resolution(resolution_m)
    scorer = load_config_scorer(config)
    circles, profiles = circle_hypotheses(height_px, config, x_scale, source, resolution_m)
    if len(circles) == 0:
        return pd.DataFrame(columns=DETECTION_COLUMNS, dtype=float)
    score = scorer.score(profiles, circles[:, 2])
    out = select_craters(circles, profiles, score, resolution_m, config, x_scale)
    LOG.info("%s: %d craters", source, len(out))
    return out


def _weighted_spread(circles: np.ndarray, weight: np.ndarray, tolerance: float = 0.25) -> tuple[float, float]:
    """Score-weighted spread of the group members consistent with its first (kept) circle, ground pixels
    (``circles`` as from :func:`_ground_circles`): RMS per-axis centre and diameter deviation from it. Consistent = centre
    and diameter within ``tolerance`` x D of it (the matching rule), so far-off members of an
    overlapping group do not inflate the sigmas."""
    ref = circles[0]
    near = ((np.hypot(circles[:, 0] - ref[0], circles[:, 1] - ref[1]) <= tolerance * ref[2])
            & (np.abs(circles[:, 2] - ref[2]) <= tolerance * ref[2]))
    w = weight[near] / weight[near].sum()
    dev = circles[near] - ref
    return float(np.sqrt(0.5 * (w * (dev[:, 0] ** 2 + dev[:, 1] ** 2)).sum())), float(np.sqrt((w * dev[:, 2] ** 2).sum()))
