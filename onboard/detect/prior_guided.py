"""Prior-guided detection: fit the catalog craters that should be in view before searching for new ones.

Given the loaded catalog (``onboard.CraterMap``, map frame) and the current pose estimate, every catalog crater
whose centre is predicted within the sensor's range and field of view is fitted with the crater model started
at its predicted rover-frame position and catalog diameter; a fit is kept when it passes the usual plausibility
tests and lies within the prediction gate. The blind search then runs on what is left.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from onboard.crater_map import CraterMap
from onboard.detect.cloud import (CloudDetectorConfig, PreparedCloud, blind_starts, fit_starts, fits_to_detections,
                                  plausible, search_craters, select_blind, suppress_overlaps)
from onboard.detect.rim_fit import RimFit
from onboard.detect.types import CraterDetections
from onboard.geometry import Pose, map_to_rover, wrap_angle


@dataclass(frozen=True)
class CatalogPrior:
    """What the rover believes: the loaded catalog, its pose estimate and the 1-sigma position error (m)."""

    cmap: CraterMap
    pose: Pose
    position_sigma_m: float


@dataclass(frozen=True)
class PriorGuidedConfig:
    """Parameters of the prior-guided fit.

    gate_sigma: a fit must land within gate_sigma * sqrt(pose sigma^2 + catalog sigma^2) + gate_floor_m of the
        predicted centre (plus gate_radius_frac of its radius).
    radius_range: allowed fitted / catalog radius ratio (a small catalog crater inflated onto a larger
        neighbouring depression was the main guided false alarm with 0.6-1.6).
    max_gate_m: cap of the gate, so a lost rover does not fit everything to everything.
    score_factor: a guided fit needs only score_factor x the blind ``min_score``: the catalog already says a crater
        of that size is there, and the gate and size tests guard against fitting noise.
    """

    gate_sigma: float = 3.0
    gate_floor_m: float = 1.0
    gate_radius_frac: float = 0.3
    radius_range: tuple[float, float] = (0.7, 1.4)
    max_gate_m: float = 8.0
    score_factor: float = 0.7


@dataclass(frozen=True)
class FieldOfView:
    """Where the sensor sees the ground: rover-frame sensor position (m), range limit (m), the bearing of the
    view axis (rad, CCW from rover +x) and the half-angle of the horizontal field of view around it
    (rad; pi = all around, as a lidar)."""

    sensor_xy: tuple[float, float] = (0.0, 0.0)
    max_range_m: float = 30.0
    half_angle_rad: float = np.pi
    axis_rad: float = 0.0


def predict_visible(prior: CatalogPrior, fov: FieldOfView, min_diameter_m: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Indices into ``prior.cmap`` and rover-frame centres (k, 2, m) of catalog craters expected in view."""
    cmap = prior.cmap
    reach = fov.max_range_m + 0.5 * float(cmap.diameter.max(initial=0.0)) + prior.position_sigma_m
    idx = cmap.query_radius(prior.pose.x, prior.pose.y, reach)
    idx = idx[cmap.diameter[idx] >= min_diameter_m]
    xy = map_to_rover(prior.pose, cmap.xy[idx])
    rel = xy - np.asarray(fov.sensor_xy)
    rng = np.hypot(rel[:, 0], rel[:, 1])
    radius = 0.5 * cmap.diameter[idx]
    bearing = np.abs(wrap_angle(np.arctan2(rel[:, 1], rel[:, 0]) - fov.axis_rad))
    margin = np.arcsin(np.clip(radius / np.maximum(rng, 1e-9), 0.0, 1.0))
    keep = (rng - radius <= fov.max_range_m) & (bearing - margin <= fov.half_angle_rad)
    return idx[keep], xy[keep]


def _gate(prior: CatalogPrior, i: int, guide: PriorGuidedConfig) -> float:
    """Distance (m) within which a fit may be taken for catalog crater ``i``."""
    r_cat = 0.5 * prior.cmap.diameter[i]
    return float(min(guide.gate_sigma * np.hypot(prior.position_sigma_m, prior.cmap.sigma[i])
                     + guide.gate_floor_m + guide.gate_radius_frac * r_cat, guide.max_gate_m))


def _compatible(fit: RimFit, prior: CatalogPrior, i: int, px: float, py: float, guide: PriorGuidedConfig) -> bool:
    """Whether ``fit`` lies within the gate of catalog crater ``i`` (predicted at px, py) with a compatible size."""
    ratio = fit.radius / (0.5 * prior.cmap.diameter[i])
    return bool(guide.radius_range[0] <= ratio <= guide.radius_range[1]
                and np.hypot(fit.cx - px, fit.cy - py) <= _gate(prior, i, guide))


@dataclass(frozen=True)
class GuidedStarts:
    """The predicted catalog craters to fit: indices into the catalog, rover-frame predicted centres (k, 2, m),
    fit starts (k, 3: cx, cy, catalog R; m) and radius bounds (k, 2, m)."""

    idx: np.ndarray
    xy: np.ndarray
    inits: np.ndarray
    bounds: np.ndarray


def guided_starts(prior: CatalogPrior, fov: FieldOfView, config: CloudDetectorConfig,
                  guide: PriorGuidedConfig = PriorGuidedConfig()) -> GuidedStarts:
    """Fit starts of the catalog craters predicted in view whose allowed radius range (``radius_range`` x the
    catalog radius, within the detector's sizes) is not empty."""
    idx, xy = predict_visible(prior, fov, config.min_diameter_m)
    r_cat = 0.5 * prior.cmap.diameter[idx]
    bounds = np.column_stack([np.maximum(guide.radius_range[0] * r_cat, 0.5 * config.min_diameter_m),
                              np.minimum(guide.radius_range[1] * r_cat, 0.5 * config.max_diameter_m)])
    ok = bounds[:, 0] < bounds[:, 1]
    return GuidedStarts(idx[ok], xy[ok], np.column_stack([xy[ok], r_cat[ok]]).reshape(-1, 3), bounds[ok])


def select_guided(starts: GuidedStarts, results: list[RimFit | None], prior: CatalogPrior, fov: FieldOfView,
                  config: CloudDetectorConfig, guide: PriorGuidedConfig = PriorGuidedConfig()
                  ) -> tuple[list[RimFit], list[int]]:
    """The fits (``results`` of ``starts``) the cloud confirms, and their catalog ids: plausible on
    ``score_factor`` x the blind score, inside the gate with a compatible size; overlapping fits suppressed with the
    nested rule (``suppress_overlaps(nested=True)``: catalog craters nest, and a 5 m crater on a 15 m crater's
    wall is a crater of its own, not a partial fit of its neighbour)."""
    fits: list[RimFit] = []
    ids: list[int] = []
    for i, (px, py), fit in zip(starts.idx, starts.xy, results):
        if (fit is not None and plausible(fit, config, fov.sensor_xy, guide.score_factor)
                and _compatible(fit, prior, i, px, py, guide)):
            fits.append(fit)
            ids.append(int(prior.cmap.ids[i]))
    kept = suppress_overlaps(fits, config.nms_factor, nested=True)
    return kept, [ids[fits.index(f)] for f in kept]


def guided_fits(cloud: PreparedCloud, prior: CatalogPrior, fov: FieldOfView, config: CloudDetectorConfig,
                guide: PriorGuidedConfig = PriorGuidedConfig()) -> tuple[list[RimFit], list[int]]:
    """Fits of the predicted catalog craters that the cloud confirms, and their catalog ids (``select_guided``)."""
    if len(cloud.x) == 0 or len(prior.cmap) == 0:
        return [], []
    starts = guided_starts(prior, fov, config, guide)
    return select_guided(starts, fit_starts(cloud, starts.inits, starts.bounds, config), prior, fov, config, guide)


def label_blind(fits: list[RimFit], prior: CatalogPrior, fov: FieldOfView, config: CloudDetectorConfig,
                taken: set[int], guide: PriorGuidedConfig = PriorGuidedConfig()) -> list[int]:
    """Catalog ids for blind-search fits that fall in the gate of a predicted crater not fitted yet (else -1)."""
    idx, xy = predict_visible(prior, fov, config.min_diameter_m)
    out = []
    for f in fits:
        best, best_d = -1, np.inf
        for i, (px, py) in zip(idx, xy):
            cid = int(prior.cmap.ids[i])
            d = float(np.hypot(f.cx - px, f.cy - py))
            if cid not in taken and d < best_d and _compatible(f, prior, i, px, py, guide):
                best, best_d = cid, d
        if best >= 0:
            taken.add(best)
        out.append(best)
    return out


def detect_in_cloud(cloud: PreparedCloud, config: CloudDetectorConfig, fov: FieldOfView,
                    prior: CatalogPrior | None = None) -> CraterDetections:
    """Craters in a prepared cloud: prior-guided fits first (when ``prior`` is given), then the blind search,
    whose finds are labelled with a predicted catalog crater when they fall in its gate."""
    if prior is None or len(cloud.x) == 0 or len(prior.cmap) == 0:
        blind = search_craters(cloud, config, fov.sensor_xy)
        return fits_to_detections(blind, config)
    # the guided starts and every blind candidate in one solve (one set of solver iterations instead of two);
    # blind candidates that the guided fits explain are dropped afterwards, as if never fitted
    starts = guided_starts(prior, fov, config)
    cands, inits, bounds = blind_starts(cloud, config, fov.sensor_xy)
    n = len(starts.inits)
    results = fit_starts(cloud, np.concatenate([starts.inits, inits]),
                         np.concatenate([starts.bounds, np.broadcast_to(bounds, (len(inits), 2))]), config)
    guided, ids = select_guided(starts, results[:n], prior, fov, config)
    blind = select_blind(cands, results[n:], config, fov.sensor_xy, exclude=guided)
    return fits_to_detections(guided + blind, config, ids + label_blind(blind, prior, fov, config, set(ids)))
