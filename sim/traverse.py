"""A rover traverse over a site: true poses, noisy wheel odometry, lidar scans and stereo pairs.

Odometry increments are in the rover frame at the previous pose (x forward, y left, metres; heading change in
radians), as ``onboard.geometry.compose`` applies them.
"""
from __future__ import annotations

import dataclasses
import json
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm import tqdm

from onboard.geometry import Pose, compose, wrap_angle
from sim.io import write_json, write_npz, write_parquet, write_png
from sim.rover import LidarConfig, StereoConfig, lidar_scan, stereo_pair
from sim.site import load_terrain
from sim.terrain import Terrain

log = logging.getLogger(__name__)

SENSORS = ("lidar", "stereo")


@dataclass(frozen=True)
class TraverseConfig:
    """Path and odometry noise (lengths in metres, angles in degrees)."""

    steps: int = 20
    step_m: float = 1.0
    turn_sigma_deg: float = 5.0          # heading change per step (or scatter about ``course_deg``), 1-sigma
    course_deg: float | None = None      # when set, each step heads along this course (CCW from east) +- noise
    waypoints: tuple[tuple[float, float], ...] | None = None   # when set (course_deg is then ignored), each step
                                         # heads for the next (x_m, y_m) not yet within step_m, +- noise; after the
                                         # last one the rover keeps its heading +- noise
    odometry_drift: float = 0.02         # 1-sigma odometry translation error per metre driven (2 %)
    heading_noise_deg_per_m: float = 0.2  # 1-sigma odometry heading error per metre driven
    start: tuple[float, float, float] | None = None   # (x_m, y_m, heading_deg); default near the centre
    margin_m: float = 10.0               # keep the rover this far inside the site
    lidar: LidarConfig = field(default_factory=LidarConfig)
    stereo: StereoConfig = field(default_factory=StereoConfig)
    stereo_pan_deg: tuple[float, ...] = (0.0,)   # mast pan of step k's stereo pair: entry k mod len (look-around)

    def __post_init__(self) -> None:
        if not self.stereo_pan_deg:
            raise ValueError("stereo_pan_deg: need at least one pan angle")
        if self.steps < 0 or self.step_m <= 0:
            raise ValueError(f"traverse needs steps >= 0 and step_m > 0, got {self.steps}, {self.step_m}")
        if self.turn_sigma_deg < 0 or self.odometry_drift < 0 or self.heading_noise_deg_per_m < 0:
            raise ValueError("traverse noise parameters must be >= 0")
        if self.waypoints is not None and (not self.waypoints or any(len(w) != 2 for w in self.waypoints)):
            raise ValueError(f"waypoints: expected a non-empty sequence of (x_m, y_m), got {self.waypoints!r}")


def simulate_path(terrain: Terrain, config: TraverseConfig, seed: int) -> pd.DataFrame:
    """True poses and dead-reckoned odometry, one row per step (step 0 = start)."""
    rng = np.random.default_rng(seed)
    half = 0.5 * terrain.config.size_m - config.margin_m
    if config.start is None:
        start = Pose(rng.uniform(-0.1, 0.1) * half, rng.uniform(-0.1, 0.1) * half, rng.uniform(-np.pi, np.pi))
    else:
        start = Pose(config.start[0], config.start[1], np.radians(config.start[2]))
    if max(abs(start.x), abs(start.y)) > half:
        raise ValueError(f"start ({start.x:.1f}, {start.y:.1f}) m is outside the site minus its margin")
    truth, odom = [start], [start]
    increments = [(0.0, 0.0, 0.0)]
    targets = list(config.waypoints or [])
    for _ in range(config.steps):
        turn = np.radians(config.turn_sigma_deg) * rng.standard_normal()
        while targets and np.hypot(targets[0][0] - truth[-1].x, targets[0][1] - truth[-1].y) < config.step_m:
            targets.pop(0)
        if targets:
            course = np.arctan2(targets[0][1] - truth[-1].y, targets[0][0] - truth[-1].x)
            turn = float(wrap_angle(course + turn - truth[-1].heading))
        elif config.course_deg is not None and config.waypoints is None:
            turn = float(wrap_angle(np.radians(config.course_deg) + turn - truth[-1].heading))
        nxt = compose(truth[-1], config.step_m, 0.0, turn)
        if max(abs(nxt.x), abs(nxt.y)) > half:                 # turn back towards the centre at the edge
            back = np.arctan2(-truth[-1].y, -truth[-1].x) - truth[-1].heading
            nxt = compose(truth[-1], config.step_m, 0.0, float(back))
            turn = float(back)
        sigma = config.odometry_drift * config.step_m
        measured = (config.step_m + sigma * rng.standard_normal(), sigma * rng.standard_normal(),
                    turn + np.radians(config.heading_noise_deg_per_m * config.step_m) * rng.standard_normal())
        truth.append(nxt)
        odom.append(compose(odom[-1], *measured))
        increments.append(measured)
    inc = np.array(increments)
    return pd.DataFrame({
        "step": np.arange(len(truth)),
        "x_m": [p.x for p in truth], "y_m": [p.y for p in truth], "heading_rad": [p.heading for p in truth],
        "z_m": terrain.height_at(np.array([p.x for p in truth]), np.array([p.y for p in truth])),
        "odom_x_m": [p.x for p in odom], "odom_y_m": [p.y for p in odom],
        "odom_heading_rad": [p.heading for p in odom],
        "odom_dx_m": inc[:, 0], "odom_dy_m": inc[:, 1], "odom_dheading_rad": inc[:, 2],
    })


def write_traverse(site_dir: str | Path, out_dir: str | Path, config: TraverseConfig = TraverseConfig(),
                   sensors: tuple[str, ...] = SENSORS, seed: int = 0) -> pd.DataFrame:
    """Simulate a traverse over the site in ``site_dir``; write poses.parquet, lidar/, stereo/, calib.json (its
    ``stereo_frames`` holds each stereo pair's calibration, which changes with ``stereo_pan_deg``)."""
    check_sensors(sensors)
    site_dir = Path(site_dir)
    terrain = load_terrain(site_dir)
    sun = json.loads((site_dir / "site.json").read_text())["sun"]
    poses = simulate_path(terrain, config, seed)
    record_traverse(terrain, poses, out_dir, config, sensors, sun["azimuth_deg"], sun["incidence_deg"], seed)
    return poses


def check_sensors(sensors: tuple[str, ...]) -> None:
    """Raise ValueError naming --sensors when a sensor name is unknown."""
    unknown = set(sensors) - set(SENSORS)
    if unknown:
        raise ValueError(f"--sensors: unknown sensor(s) {sorted(unknown)}; choose from {list(SENSORS)}")


def stereo_frame(terrain: Terrain, pose: Pose, camera: StereoConfig, sun_azimuth_deg: float,
                 sun_incidence_deg: float, seed: int, step: int, pan_deg: float) -> tuple[np.ndarray, np.ndarray, dict]:
    """The stereo pair (left, right, calib; ``sim.rover.stereo_pair``) of traverse ``seed``'s frame ``step`` at the
    true ``pose`` with the mast turned ``pan_deg`` (deg CCW from the rover's +x); the image noise depends only on
    (seed, step), so a frame rendered later at another pan (active pointing) is as the logged ones."""
    return stereo_pair(terrain, pose, dataclasses.replace(camera, pan_deg=pan_deg), sun_azimuth_deg,
                       sun_incidence_deg, seed=seed * 100003 + 2 * step)


def record_traverse(terrain: Terrain, poses: pd.DataFrame, out_dir: str | Path, config: TraverseConfig,
                    sensors: tuple[str, ...], sun_azimuth_deg: float, sun_incidence_deg: float, seed: int) -> None:
    """Sensor data at every pose of ``poses`` (simulate_path columns) into ``out_dir``."""
    out = Path(out_dir)
    calib: dict = {"lidar": dataclasses.asdict(config.lidar)}
    for row in tqdm(poses.itertuples(index=False), total=len(poses), desc="traverse", unit="step"):
        pose = Pose(row.x_m, row.y_m, row.heading_rad)
        k = int(row.step)
        if "lidar" in sensors:
            points = lidar_scan(terrain, pose, config.lidar, seed=seed * 100003 + k)
            write_npz(out / "lidar" / f"scan_{k:04d}.npz", points=points, pose=pose.as_array(),
                      frame=np.array("rover: x forward, y left, z up, origin on the ground under the rover"))
        if "stereo" in sensors:
            left, right, frame_calib = stereo_frame(terrain, pose, config.stereo, sun_azimuth_deg, sun_incidence_deg,
                                                    seed, k, config.stereo_pan_deg[k % len(config.stereo_pan_deg)])
            calib.setdefault("stereo", frame_calib)              # step 0's; every step's in stereo_frames
            calib.setdefault("stereo_frames", []).append(frame_calib)
            write_png(out / "stereo" / f"left_{k:04d}.png", left)
            write_png(out / "stereo" / f"right_{k:04d}.png", right)
    write_json(out / "calib.json", calib)
    write_parquet(out / "poses.parquet", poses)
    log.info("traverse of %d steps written to %s", len(poses) - 1, out)
