"""2.5-D Monte Carlo world of the localization benchmark: crater fields, catalogs, traverses, detections, odometry.

The seed paper's environment: uniform crater centres, diameters from a truncated power law, detections = the
craters within a range perturbed in position and diameter, 2 % odometry noise. Harder variants add missed and
false detections, craters missing from the catalog and catalog position errors.
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from onboard import CraterMap, Pose
from onboard.geometry import compose, map_to_rover, wrap_angle
from onboard.motion import MotionNoise

#: Heading drift (rad/m) of the harder scenarios: 0.03 deg per metre, a wheel-odometry/gyro figure.
GYRO_DRIFT_RAD_PER_M = 0.0005


@dataclass(frozen=True)
class WorldConfig:
    """One benchmark scenario.

    size_m: side of the square tile (m), centred on the origin. n_craters: craters on the tile.
    d_min_m, d_max_m, alpha: diameters from a power law with cumulative exponent ``alpha`` truncated to [min, max].
    range_m: detection range (m). pos_sigma_m, diam_sigma_m: detection errors (1-sigma, m).
    p_detect: probability of detecting an in-range crater. false_per_step: mean false detections per step.
    catalog_missing: fraction of craters absent from the catalog. catalog_sigma_m: catalog position error (m).
    length_m, step_m: traverse length and odometry/detection step (m).
    prior_sigma: prior 1-sigma (m, m, deg). translation_rel: odometry error of every increment (forward, lateral
    and turn) as a fraction of it, the seed paper's "2 % odometry noise". heading_per_m: an extra heading drift per
    metre driven (rad/m, gyro-like); 0 in the paper's environment, ``GYRO_DRIFT_RAD_PER_M`` in the harder scenarios.
    """

    size_m: float = 400.0
    n_craters: int = 100
    d_min_m: float = 2.0
    d_max_m: float = 20.0
    alpha: float = 1.0
    range_m: float = 40.0
    pos_sigma_m: float = 3.0
    diam_sigma_m: float = 1.0
    p_detect: float = 1.0
    false_per_step: float = 0.0
    catalog_missing: float = 0.0
    catalog_sigma_m: float = 0.0
    length_m: float = 300.0
    step_m: float = 2.0
    prior_sigma: tuple[float, float, float] = (2.0, 2.0, 2.0)
    translation_rel: float = 0.02
    heading_per_m: float = 0.0

    @property
    def prior_sigma_rad(self) -> tuple[float, float, float]:
        """The prior 1-sigma in (m, m, rad)."""
        return self.prior_sigma[0], self.prior_sigma[1], float(np.deg2rad(self.prior_sigma[2]))

    def motion(self) -> MotionNoise:
        """The odometry error model of this world."""
        return MotionNoise(translation_rel=self.translation_rel, heading_per_m=self.heading_per_m,
                           heading_rel=self.translation_rel)


@dataclass
class World:
    """Ground truth craters (x, y, d), the onboard catalog, and the scenario."""

    truth: np.ndarray
    catalog: CraterMap
    config: WorldConfig


def power_law_diameters(n: int, d_min: float, d_max: float, alpha: float, rng: np.random.Generator) -> np.ndarray:
    """``n`` diameters (m) with cumulative distribution N(>D) ~ D^-alpha truncated to [d_min, d_max]."""
    u = rng.random(n)
    a, b = d_min**-alpha, d_max**-alpha
    return (a - u * (a - b)) ** (-1.0 / alpha)


def make_world(cfg: WorldConfig, seed: int) -> World:
    """Random crater field and its catalog (masked and perturbed as the scenario says)."""
    rng = np.random.default_rng(seed)
    half = cfg.size_m / 2.0
    xy = rng.uniform(-half, half, (cfg.n_craters, 2))
    d = power_law_diameters(cfg.n_craters, cfg.d_min_m, cfg.d_max_m, cfg.alpha, rng)
    truth = np.column_stack([xy, d])
    keep = rng.random(cfg.n_craters) >= cfg.catalog_missing
    cat_xy = xy[keep] + rng.normal(0.0, cfg.catalog_sigma_m, (int(keep.sum()), 2)) if cfg.catalog_sigma_m else xy[keep]
    catalog = CraterMap(cat_xy[:, 0], cat_xy[:, 1], d[keep], sigma=np.full(int(keep.sum()), cfg.catalog_sigma_m),
                        ids=np.nonzero(keep)[0])
    return World(truth, catalog, cfg)


def make_traverse(cfg: WorldConfig, seed: int, margin_m: float = 30.0) -> list[Pose]:
    """True poses every ``step_m`` along a smooth random drive that stays ``margin_m`` inside the tile."""
    rng = np.random.default_rng(seed + 7_919)
    half = cfg.size_m / 2.0 - margin_m
    pose = Pose(rng.uniform(-half, half) * 0.5, rng.uniform(-half, half) * 0.5, rng.uniform(-np.pi, np.pi))
    poses = [pose]
    turn = 0.0
    for _ in range(int(round(cfg.length_m / cfg.step_m))):
        ahead = compose(pose, 3.0 * margin_m, 0.0, 0.0)
        if max(abs(ahead.x), abs(ahead.y)) > half:  # steer towards the centre near the edge
            to_c = wrap_angle(np.arctan2(-pose.y, -pose.x) - pose.heading)
            turn = float(np.clip(to_c, -0.15, 0.15))
        else:
            turn = float(np.clip(0.9 * turn + rng.normal(0.0, 0.03), -0.1, 0.1))
        pose = compose(pose, cfg.step_m, 0.0, turn)
        poses.append(pose)
    return poses


def odometry(poses: list[Pose], cfg: WorldConfig, rng: np.random.Generator) -> np.ndarray:
    """(n-1, 3) noisy odometry increments (dx forward, dy left, dheading) between successive true poses."""
    out = np.zeros((len(poses) - 1, 3))
    motion = cfg.motion()
    for i, (a, b) in enumerate(zip(poses[:-1], poses[1:])):
        rel = map_to_rover(a, np.array([[b.x, b.y]]))[0]
        dh = wrap_angle(b.heading - a.heading)
        out[i] = np.array([rel[0], rel[1], dh]) + rng.standard_normal(3) * motion.sigmas(rel[0], rel[1], dh)
    return out


def detect(world: World, pose: Pose, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Detections (k, 4) at ``pose`` (rover frame: x, y, diameter, sigma) and the truth rows of the true ones."""
    cfg = world.config
    z = map_to_rover(pose, world.truth[:, :2])
    seen = np.nonzero((np.hypot(z[:, 0], z[:, 1]) <= cfg.range_m) & (rng.random(len(z)) < cfg.p_detect))[0]
    det = np.column_stack([z[seen] + rng.normal(0.0, cfg.pos_sigma_m, (len(seen), 2)),
                           np.maximum(world.truth[seen, 2] + rng.normal(0.0, cfg.diam_sigma_m, len(seen)), 0.5)])
    n_false = rng.poisson(cfg.false_per_step)
    if n_false:
        r = cfg.range_m * np.sqrt(rng.random(n_false))
        a = rng.uniform(-np.pi, np.pi, n_false)
        fd = power_law_diameters(n_false, cfg.d_min_m, cfg.d_max_m, cfg.alpha, rng)
        det = np.vstack([det, np.column_stack([r * np.cos(a), r * np.sin(a), fd])])
    det = np.column_stack([det, np.full(len(det), cfg.pos_sigma_m)])
    return det[rng.permutation(len(det))] if len(det) else np.zeros((0, 4)), seen


def read_scc(path: str | Path) -> tuple[float, np.ndarray]:
    """Area (m^2) and crater diameters (m) of a craterstats spatial crater count (.scc)."""
    text = Path(path).read_text()
    m = re.search(r"Area_size 1 = ([0-9.eE+-]+)", text)
    if m is None or "crater = {" not in text:
        raise ValueError(f"{path}: not a craterstats .scc crater count")
    body = text.split("crater = {", 1)[1].split("\n", 1)[1].split("}", 1)[0]
    diam_km = np.array([float(line.split()[0]) for line in body.strip().splitlines() if line.strip()])
    return float(m.group(1)) * 1e6, diam_km * 1e3


def density_from_count(area_m2: float, diameters_m: np.ndarray, d_min_m: float,
                       max_slope: float = 2.0) -> tuple[float, float]:
    """Cumulative density (1/m^2) of craters >= ``d_min_m`` extrapolated from a count, and the slope used.

    The cumulative slope is the maximum-likelihood (Hill) estimate above the count's completeness diameter
    (taken as 1.5 x its smallest crater) and is capped at ``max_slope`` (small craters in equilibrium).
    """
    dc = 1.5 * diameters_m.min()
    big = diameters_m[diameters_m >= dc]
    slope = min(len(big) / float(np.log(big / dc).sum()), max_slope)
    return len(big) / area_m2 * (dc / d_min_m) ** slope, slope
