"""Geometric crater detection in a rover-frame point cloud (shared by the lidar and stereo front ends).

Stages: thinning -> local ground model (``ground``) -> free-space samples of the sensor rays (``freespace``) ->
multi-scale depression blobs (``depression``) -> crater model fit of every candidate from two starts, all in one
vectorised solve (``rim_fit``) -> plausibility tests (and, for blind finds, depth / D floors) -> non-maximum
suppression.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from onboard.detect.depression import Candidate, DepressionConfig, find_depressions
from onboard.detect.freespace import FreeSpaceConfig, free_space_samples
from onboard.detect.ground import GroundConfig, GroundModel, fit_ground
from onboard.detect.rim_fit import RimFit, RimFitConfig, fit_craters
from onboard.detect.types import CraterDetections

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class CloudDetectorConfig:
    """Parameters of the point-cloud crater detector (metres unless stated).

    min_diameter_m / max_diameter_m: diameters that may be reported.
    max_range_m: points and crater centres farther from the sensor are ignored.
    min_score: minimum soft-L1 cost reduction of the crater model over flat ground (noise-normalised units).
    score_scale: score at which confidence reaches 1 - 1/e.
    depth_ratio: allowed rim-to-floor depth / diameter range.
    min_inside: minimum number of points inside the fitted rim.
    min_core: a fit whose rim encloses the sensor needs at least this many observations (points or free-space
        samples) within half its radius of the centre: from inside a crater the sensor sees the bowl all round,
        so an unobserved middle is the sensor's own blind disc (~3 m radius under the 1.8 m lidar mast), which
        fits as a deep bowl centred on the rover (a prior-guided start beside it did). Fits seen from outside
        are exempt: a far bowl often lies between two lidar rings.
    min_points: clouds with fewer points in range give no detections.
    thin_cell_m: the cloud keeps one point per cube of this side (the dense returns next to the rover add cost,
        not information).
    far_wall_shift: second starting centre, shifted towards the sensor by this fraction of the radius guess
        (only the far wall of a crater is visible from outside it, so its blob lies beyond the centre); the better
        plausible fit of the two starts is kept.
    nms_factor: of two detections whose centres are closer than nms_factor * the larger radius, the weaker goes
        (1.0: no find inside a stronger one's rim; partial fits on a big crater's wall were false alarms).
        Prior-guided fits compare with the smaller radius instead (catalog craters nest; ``guided_fits``).
    blind_min_depth_ratio: blind-search finds need at least this depth / D (most lidar false alarms are shallow
        fits, d/D 0.06-0.08, to undulations between rings).
    far_start_m / far_min_depth_ratio: blind-search finds whose centre lies farther than far_start_m from the
        sensor need a depth / D of at least far_min_depth_ratio: two or three sparse far rings make shallow
        undulations look like a crater (this replaced a score threshold growing with range, which rejected
        more true far craters for the same false-alarm rate).
        Prior-guided fits keep the plain tests (``depth_ratio``), since the catalog already vouches for them; so
        the blind search alone reports no crater shallower than these floors.
    """

    min_diameter_m: float = 3.0
    max_diameter_m: float = 40.0
    max_range_m: float = 25.0
    min_score: float = 180.0
    score_scale: float = 150.0
    depth_ratio: tuple[float, float] = (0.06, 0.4)
    min_inside: int = 6
    min_core: int = 1
    min_points: int = 50
    thin_cell_m: float = 0.15
    far_wall_shift: float = 0.6
    nms_factor: float = 1.0
    blind_min_depth_ratio: float = 0.08
    far_start_m: float = 10.0
    far_min_depth_ratio: float = 0.1
    ground: GroundConfig = field(default_factory=GroundConfig)
    depression: DepressionConfig = field(default_factory=DepressionConfig)
    free_space: FreeSpaceConfig = field(default_factory=FreeSpaceConfig)
    rim: RimFitConfig = field(default_factory=RimFitConfig)


def validate_points(points: np.ndarray, name: str = "points") -> np.ndarray:
    """(N, 3) float array of the finite rows of ``points``; raises ValueError on a wrong shape."""
    pts = np.asarray(points, dtype=float)
    if pts.size == 0:
        return np.zeros((0, 3))
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"{name}: expected an (N, 3) array of x_forward, y_left, z_up metres, got shape {pts.shape}")
    pts = pts[:, :3]
    return pts[finite_rows(pts)] if not np.isfinite(pts).all() else pts


def finite_rows(a: np.ndarray) -> np.ndarray:
    """Bool mask of the rows of the 2-D array ``a`` whose entries are all finite."""
    return np.all(np.isfinite(a), axis=1)


def plausible(fit: RimFit, config: CloudDetectorConfig, sensor_xy: tuple[float, float],
              score_factor: float = 1.0) -> bool:
    """Whether a fitted crater passes the size, depth, support (``min_inside``, ``min_core``), score
    (``score_factor`` x ``min_score``) and range tests (``sensor_xy``: rover frame, m)."""
    diameter = 2.0 * fit.radius
    ratio = fit.depth / diameter
    rng = np.hypot(fit.cx - sensor_xy[0], fit.cy - sensor_xy[1])
    return bool(not fit.at_bound and config.min_diameter_m <= diameter <= config.max_diameter_m
                and config.depth_ratio[0] <= ratio <= config.depth_ratio[1]
                and fit.n_inside >= config.min_inside and (rng > fit.radius or fit.n_core >= config.min_core)
                and fit.score >= score_factor * config.min_score
                and rng <= config.max_range_m)


def blind_accept(fit: RimFit, config: CloudDetectorConfig, sensor_xy: tuple[float, float]) -> bool:
    """Whether a plausible blind-search fit also clears the blind depth / D floors: ``blind_min_depth_ratio``, and
    ``far_min_depth_ratio`` beyond ``far_start_m`` from the sensor (``sensor_xy``: rover frame, m)."""
    ratio = fit.depth / (2.0 * fit.radius)
    far = float(np.hypot(fit.cx - sensor_xy[0], fit.cy - sensor_xy[1])) > config.far_start_m
    return bool(ratio >= (max(config.blind_min_depth_ratio, config.far_min_depth_ratio) if far
                          else config.blind_min_depth_ratio))


def fits_to_detections(fits: list[RimFit], config: CloudDetectorConfig,
                       catalog_ids: list[int] | None = None) -> CraterDetections:
    """Convert crater fits to ``CraterDetections`` (confidence from the fit score)."""
    ids = catalog_ids if catalog_ids is not None else [-1] * len(fits)
    return CraterDetections.from_rows([
        {"x_forward_m": f.cx, "y_left_m": f.cy, "diameter_m": 2 * f.radius, "sigma_m": f.sigma_xy,
         "confidence": 1.0 - np.exp(-f.score / config.score_scale), "depth_m": f.depth, "catalog_id": cid}
        for f, cid in zip(fits, ids)])


def suppress_overlaps(fits: list[RimFit], factor: float, keep: list[RimFit] | None = None,
                      nested: bool = False) -> list[RimFit]:
    """Non-maximum suppression by score: a fit goes when its centre lies within ``factor`` x the larger radius of
    a stronger (or already accepted, ``keep``) fit's centre; with ``nested``, within ``factor`` x the smaller
    radius, so a crater inside a larger one's rim survives and only near-concentric duplicates go."""
    pick = min if nested else max
    accepted = list(keep or [])
    n_keep = len(accepted)
    for f in sorted(fits, key=lambda f: -f.score):
        if all(np.hypot(f.cx - a.cx, f.cy - a.cy) > factor * pick(f.radius, a.radius) for a in accepted):
            accepted.append(f)
    return accepted[n_keep:]


def first_per_cell(cell: np.ndarray) -> np.ndarray:
    """Ascending indices of the first row of each distinct row of the (N, 3) integer array ``cell`` (as
    ``np.unique(..., return_index=True)`` gives them, sorted), i.e. the points kept by thinning."""
    if not len(cell):
        return np.zeros(0, dtype=np.int64)
    key = cell[:, 0] * 1_000_003 + cell[:, 1] * 1009 + cell[:, 2]
    key = key - key.min()
    n = len(key)
    if int(key.max()) >= np.iinfo(np.int64).max // n:       # cannot pack (key, index) into one int64
        return np.sort(np.unique(key, return_index=True)[1])
    packed = np.sort(key * n + np.arange(n))                # sorted by cell, then by index within a cell
    cells = packed // n
    starts = np.concatenate([[True], cells[1:] != cells[:-1]])
    return np.sort(packed[starts] % n)


@dataclass(frozen=True)
class PreparedCloud:
    """A point cloud cropped to the detection range with its ground model: rover-frame ``x, y`` (m), heights
    ``dz`` above the local ground (m), height noise ``sigma`` (m) and ``bound`` marking free-space samples (upper
    bounds on the terrain, see ``freespace``) appended after the real points."""

    x: np.ndarray
    y: np.ndarray
    dz: np.ndarray
    sigma: np.ndarray
    bound: np.ndarray
    ground: GroundModel | None
    tree: cKDTree | None


def prepare_cloud(points: np.ndarray, sigma: np.ndarray, config: CloudDetectorConfig,
                  sensor: tuple[float, float, float] = (0.0, 0.0, 1.0)) -> PreparedCloud:
    """Crop ``points`` (N, 3, rover frame, m) to ``max_range_m`` of the ``sensor`` origin (rover frame, m), fit
    the local ground, and add the free-space samples of the sensor rays.

    ``sigma`` is the per-point height noise (m, shape (N,)). Non-finite rows are dropped.
    """
    pts = np.asarray(points, float).reshape(-1, 3)
    sig = np.broadcast_to(np.asarray(sigma, float), (len(pts),))
    rng = np.hypot(pts[:, 0] - sensor[0], pts[:, 1] - sensor[1])
    keep = rng <= config.max_range_m
    if not (np.isfinite(pts).all() and np.isfinite(sig).all()):
        keep &= finite_rows(pts) & np.isfinite(sig)
    pts, sig = pts[keep], sig[keep]
    first = first_per_cell(np.floor(pts / config.thin_cell_m).astype(np.int64))
    pts, sig = pts[first], sig[first]
    if len(pts) < config.min_points:
        empty = np.zeros(0)
        return PreparedCloud(empty, empty, empty, empty, np.zeros(0, bool), None, None)
    ground = fit_ground(pts, config.ground, extent_m=config.max_range_m + abs(sensor[0]) + abs(sensor[1]))
    dz = pts[:, 2] - ground.height_at(pts[:, 0], pts[:, 1])
    fx, fy, fdz = free_space_samples(pts, np.asarray(sensor, float), ground, config.free_space)
    fsig = np.full(len(fx), float(np.median(sig)))
    x, y = np.concatenate([pts[:, 0], fx]), np.concatenate([pts[:, 1], fy])
    return PreparedCloud(x, y, np.concatenate([dz, fdz]), np.concatenate([sig, fsig]),
                         np.concatenate([np.zeros(len(pts), bool), np.ones(len(fx), bool)]), ground,
                         cKDTree(np.column_stack([x, y])))


def blind_starts(cloud: PreparedCloud, config: CloudDetectorConfig, sensor_xy: tuple[float, float] = (0.0, 0.0)
                 ) -> tuple[list[Candidate], np.ndarray, np.ndarray]:
    """Depression candidates of ``cloud`` and their fit starts: (candidates, starts (2k, 3: cx, cy, R; m, rover
    frame), radius bounds (2,), m). Two starts per candidate: the blob centre, and one shifted towards the sensor
    (``far_wall_shift``; the far-wall blob of a crater seen from outside lies beyond its centre)."""
    bounds = np.array([0.5 * config.min_diameter_m, 0.5 * config.max_diameter_m])
    if len(cloud.x) == 0:
        return [], np.zeros((0, 3)), bounds
    cands = find_depressions(cloud.x, cloud.y, cloud.dz, config.depression, sensor_xy)
    inits = [start for c in cands for start in
             ((c.cx, c.cy, c.radius), (c.cx - config.far_wall_shift * c.radius * c.view_dir[0],
                                       c.cy - config.far_wall_shift * c.radius * c.view_dir[1], 1.2 * c.radius))]
    return cands, np.asarray(inits, float).reshape(-1, 3), bounds


def explained(cands: list[Candidate], exclude: list[RimFit] | None) -> np.ndarray:
    """Bool per candidate: whether its centre lies inside the rim of one of the fits ``exclude``."""
    return np.array([any(np.hypot(c.cx - e.cx, c.cy - e.cy) < e.radius for e in exclude or []) for c in cands],
                    dtype=bool)


def select_blind(cands: list[Candidate], results: list[RimFit | None], config: CloudDetectorConfig,
                 sensor_xy: tuple[float, float] = (0.0, 0.0), exclude: list[RimFit] | None = None) -> list[RimFit]:
    """The accepted blind finds from the fits ``results`` of ``blind_starts`` (two per candidate): per candidate
    the better plausible fit of its two starts if it clears the blind depth / D floors, then non-maximum
    suppression. Candidates inside one of ``exclude`` (craters already explained, e.g. by prior-guided fits) are
    dropped, and so are fits overlapping one of them."""
    fits: list[RimFit] = []
    for pair, done in zip(zip(results[0::2], results[1::2]), explained(cands, exclude)):
        if done:
            continue
        ok = [f for f in pair if f is not None and plausible(f, config, sensor_xy)]
        best = max(ok, key=lambda f: f.score, default=None)
        if best is not None and blind_accept(best, config, sensor_xy):
            fits.append(best)
    accepted = suppress_overlaps(fits, config.nms_factor, keep=exclude)
    log.debug("blind search: %d candidates fitted, %d accepted", len(fits), len(accepted))
    return accepted


def fit_starts(cloud: PreparedCloud, inits: np.ndarray, bounds: np.ndarray, config: CloudDetectorConfig
               ) -> list[RimFit | None]:
    """``rim_fit.fit_craters`` of the starts ``inits`` (k, 3; m, rover frame) with radius ``bounds`` ((k, 2) or
    (2,), m) on ``cloud``."""
    return fit_craters(cloud.x, cloud.y, cloud.dz, cloud.sigma, cloud.bound, inits, bounds, config.rim, cloud.tree)


def search_craters(cloud: PreparedCloud, config: CloudDetectorConfig, sensor_xy: tuple[float, float] = (0.0, 0.0),
                   exclude: list[RimFit] | None = None) -> list[RimFit]:
    """Blind search: segment depressions in ``cloud`` and fit a crater to each; returns the accepted fits.

    Candidates inside one of ``exclude`` (craters already explained, e.g. by prior-guided fits) are not fitted,
    and fits overlapping one of them are dropped.
    """
    cands, inits, bounds = blind_starts(cloud, config, sensor_xy)
    free = ~explained(cands, exclude)
    cands = [c for c, f in zip(cands, free) if f]
    results = fit_starts(cloud, inits[np.repeat(free, 2)], bounds, config) if len(cands) else []
    return select_blind(cands, results, config, sensor_xy, exclude)
