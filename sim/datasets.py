"""The seed paper's datasets, regenerated from the simulator (``python -m sim datasets``).

- ``stereo``: stereo pairs approaching single craters: 4 diameters (5-20 m) x 4 approach directions x 16
  near-rim distances (5-20 m, 1 m apart) x 7 sun incidences (0-80 deg) = 1,792 pairs.
- ``rsim``: RSIM-like lidar drives on a 320 m x 320 m map, ~10 m steps along the diagonal, +-5 deg heading
  scatter per step.
- ``rumker``: 50 steps of 1 m past 4 craters; ``apollo``: 20 steps of 1 m past 2 craters (lidar and stereo).
Each dataset directory holds its truth (``truth/{dem.tif, albedo.tif, craters.parquet, boulders.parquet}``)
and an ``index.parquet`` (stereo) or ``poses.parquet`` (traverses).
"""
from __future__ import annotations

import itertools
import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from catalog.crs import site_crs
from onboard.geometry import Pose
from sim.io import write_json, write_parquet, write_png
from sim.rover import StereoConfig, stereo_pair
from sim.sfd import SizeFrequency
from sim.site import SiteConfig, write_truth
from sim.terrain import TerrainConfig, add_crater, make_terrain
from sim.traverse import TraverseConfig, record_traverse, simulate_path

log = logging.getLogger(__name__)

DATASETS = ("stereo", "rsim", "rumker", "apollo")


@dataclass(frozen=True)
class StereoCraterSpec:
    """Grid of the stereo crater dataset (metres, degrees)."""

    diameters_m: tuple[float, ...] = (5.0, 10.0, 15.0, 20.0)
    approach_deg: tuple[float, ...] = (0.0, 90.0, 180.0, 270.0)   # direction of travel, relative to the sun azimuth
    rim_distances_m: tuple[float, ...] = tuple(float(d) for d in range(5, 21))
    sun_incidences_deg: tuple[float, ...] = tuple(np.round(np.linspace(0.0, 80.0, 7), 2))
    sun_azimuth_deg: float = 90.0
    tile_m: float = 160.0
    res_m: float = 0.1
    background_density: float = 0.3        # fraction of the default crater density around the target crater


@dataclass(frozen=True)
class ShortTraverseSpec:
    """A straight traverse past a few craters: (along-track, cross-track offset, diameter) per crater (m)."""

    steps: int
    step_m: float
    craters: tuple[tuple[float, float, float], ...]
    size_m: float = 200.0
    res_m: float = 0.1
    sun_azimuth_deg: float = 120.0
    sun_incidence_deg: float = 55.0


RUMKER = ShortTraverseSpec(steps=50, step_m=1.0, craters=((8.0, 9.0, 6.0), (20.0, -11.0, 9.0),
                                                         (33.0, 8.0, 5.0), (45.0, -10.0, 12.0)))
APOLLO = ShortTraverseSpec(steps=20, step_m=1.0, craters=((6.0, 8.0, 7.0), (15.0, -9.0, 10.0)),
                           sun_azimuth_deg=95.0, sun_incidence_deg=70.0)


def write_datasets(out_dir: str | Path, which: tuple[str, ...] = DATASETS, limit: int | None = None,
                   seed: int = 0) -> None:
    """Write the chosen datasets under ``out_dir/<name>``; ``limit`` caps pairs or steps per dataset."""
    unknown = set(which) - set(DATASETS)
    if unknown:
        raise ValueError(f"--which: unknown dataset(s) {sorted(unknown)}; choose from {list(DATASETS)}")
    if limit is not None and limit < 1:
        raise ValueError(f"--limit must be >= 1, got {limit}")
    out = Path(out_dir)
    for name in which:
        log.info("dataset %s", name)
        if name == "stereo":
            stereo_craters(out / "stereo", StereoCraterSpec(), limit, seed)
        elif name == "rsim":
            rsim_drive(out / "rsim", limit, seed)
        else:
            short_traverse(out / name, RUMKER if name == "rumker" else APOLLO, limit, seed)


def _crs():
    defaults = SiteConfig()
    return site_crs(defaults.lon0_deg, defaults.lat0_deg)


def stereo_craters(out: Path, spec: StereoCraterSpec, limit: int | None, seed: int) -> pd.DataFrame:
    """Stereo pairs looking at one crater per diameter tile; returns the index (also index.parquet)."""
    grid = list(itertools.product(spec.diameters_m, spec.approach_deg, spec.rim_distances_m, spec.sun_incidences_deg))
    grid = grid[:limit] if limit else grid
    config = StereoConfig(max_range_m=0.4 * spec.tile_m)
    rows, terrains = [], {}
    for k, (diameter, approach, distance, incidence) in enumerate(tqdm(grid, desc="stereo pairs", unit="pair")):
        if diameter not in terrains:
            sparse = SizeFrequency(n_ref_per_km2=SizeFrequency().n_ref_per_km2 * spec.background_density)
            tcfg = TerrainConfig(size_m=spec.tile_m, res_m=spec.res_m, sfd=sparse)
            terrain = make_terrain(tcfg, seed=seed + int(diameter))
            add_crater(terrain, 0.0, 0.0, diameter, degradation=0.1)
            terrains[diameter] = terrain
            write_truth(out / f"d{int(diameter):02d}m" / "truth", terrain, _crs())
        terrain = terrains[diameter]
        travel = np.radians(90.0 - (spec.sun_azimuth_deg + approach))   # map direction of travel (CCW from east)
        back = 0.5 * diameter + distance
        pose = Pose(-back * np.cos(travel), -back * np.sin(travel), float(travel))
        left, right, calib = stereo_pair(terrain, pose, config, spec.sun_azimuth_deg, incidence, seed=seed + k)
        name = f"d{int(diameter):02d}m/pair_{k:05d}"
        write_png(out / f"{name}_left.png", left)
        write_png(out / f"{name}_right.png", right)
        rows.append({"pair_id": k, "left": f"{name}_left.png", "right": f"{name}_right.png",
                     "diameter_m": diameter, "approach_deg": approach, "rim_distance_m": distance,
                     "sun_azimuth_deg": spec.sun_azimuth_deg, "sun_incidence_deg": incidence,
                     "x_m": pose.x, "y_m": pose.y, "heading_rad": pose.heading,
                     "crater_x_forward_m": back, "crater_y_left_m": 0.0})
    index = pd.DataFrame(rows)
    write_parquet(out / "index.parquet", index)
    write_json(out / "calib.json", calib)
    return index


def rsim_drive(out: Path, limit: int | None, seed: int, size_m: float = 320.0, step_m: float = 10.0) -> pd.DataFrame:
    """RSIM-like lidar drive corner to corner along the diagonal of a 320 m map."""
    terrain = make_terrain(TerrainConfig(size_m=size_m, res_m=0.2), seed=seed + 500)
    start = -0.5 * size_m + 20.0
    steps = int(np.floor(np.sqrt(2.0) * (size_m - 40.0) / step_m))
    steps = min(steps, limit - 1) if limit else steps
    # heading scatter of 3 deg (1-sigma) about the diagonal: within +-5 deg at most steps
    config = TraverseConfig(steps=steps, step_m=step_m, turn_sigma_deg=3.0, course_deg=45.0,
                            start=(start, start, 45.0), margin_m=5.0)
    poses = simulate_path(terrain, config, seed)
    write_truth(out / "truth", terrain, _crs())
    record_traverse(terrain, poses, out, config, ("lidar",), 120.0, 55.0, seed)
    return poses


def short_traverse(out: Path, spec: ShortTraverseSpec, limit: int | None, seed: int) -> pd.DataFrame:
    """A straight traverse eastwards through the site centre, past the spec's craters (lidar and stereo)."""
    terrain = make_terrain(TerrainConfig(size_m=spec.size_m, res_m=spec.res_m), seed=seed + 700 + spec.steps)
    x0 = -0.5 * spec.steps * spec.step_m
    for along, across, diameter in spec.craters:
        add_crater(terrain, x0 + along, across, diameter, degradation=0.15)
    steps = min(spec.steps, limit - 1) if limit else spec.steps
    config = TraverseConfig(steps=steps, step_m=spec.step_m, turn_sigma_deg=0.0, start=(x0, 0.0, 0.0))
    poses = simulate_path(terrain, config, seed)
    write_truth(out / "truth", terrain, _crs())
    record_traverse(terrain, poses, out, config, ("lidar", "stereo"), spec.sun_azimuth_deg,
                    spec.sun_incidence_deg, seed)
    return poses

