"""``python -m pipelines.traverse --site NAME`` (``make traverse``): closed-loop rover traverse against the catalog.

The simulator drives a rover across the site (``build/NAME/site``) and logs true poses, noisy odometry, lidar scans
and stereo pairs under ``build/NAME/traverse/sim``. For every sensor (lidar, stereo) and localizer (particle filter,
parametric matcher) the onboard ``Localizer`` then replays the log: odometry + sensor frame -> crater detection ->
matching against the catalog that the ground pipeline built (``build/NAME/catalog``; never the simulator's truth)
-> pose. Writes ``summary.json`` (per sensor and localizer: median and 3-sigma position error, 3-sigma heading
error, dead-reckoning final error, distance, median cycle CPU time per step (all its frames; per frame in
``cycle_ms_per_frame_median``), and the diagnostics below), ``traverse.png`` and
``error_vs_distance.png``. Dead reckoning integrates the same odometry from the same initial belief as the
localizers; the localizers are given the simulator's odometry noise model (their motion model matches the drive).

Diagnostics: ``*_after_fix`` = the same percentiles from the first step whose own heading 1-sigma fell below half
the prior's (``fix_step``); ``heading_bound_3sigma_median_deg`` = the median over steps of 3x the posterior
Cramer-Rao bound of heading (``onboard.crb.PosteriorCRB`` on the true poses, with the odometry model and the
catalog craters that the used detections matched, at their reported sigmas): what the detections and odometry
allow at best. Per step, ``steps_<sensor>_<localizer>.csv`` also holds the estimate's position 1-sigma, its
position NEES against the truth (chi-square with 2 degrees of freedom when the covariance is honest),
``n_matched`` (detections the estimator explains by a catalog crater), ``n_used_unexplained`` (used detections that
no catalog crater lies within 2 m of when placed with the TRUE pose: false alarms or wrong fits that the gate let
in; evaluation only) and ``widened`` (the integrity monitor re-started the estimator around its estimate).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
import pandas as pd
from tqdm import tqdm

from catalog.atomic import atomic_path, write_text_atomic
from onboard import Pose
from onboard.crb import PosteriorCRB
from onboard.detect import CraterDetections, LidarDetectorConfig
from onboard.geometry import compose, rover_to_map, wrap_angle
from onboard.localizer import GateConfig, Localizer, LocalizerConfig
from onboard.motion import MotionNoise
from onboard.tiles import read_craters
from pipelines.cli import configure_logging, run_job
from pipelines.figures import save_png
from pipelines.traverse_frames import SensorFrames

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402  (backend chosen first)
from matplotlib.collections import LineCollection  # noqa: E402

log = logging.getLogger("pipelines.traverse")

BUILD_ROOT = Path("build")
SENSORS = ("lidar", "stereo")
LOCALIZERS = ("pf", "parametric")
POINTING = ("fixed", "catalog", "panorama")


@dataclass(frozen=True)
class TraverseRunConfig:
    """The closed-loop run (lengths in metres, angles in degrees).

    steps / step_m / turn_sigma_deg: the simulated drive (sized so that the whole ``make demo`` stays in 15 min).
    seed: seed of the drive, the sensor noise and the initial-pose draw (held out from all tuning).
    prior_sigma_m / prior_sigma_deg: 1-sigma error of the initial pose given to the localizers (the initial
        estimate is drawn from it around the true start).
    sensors / localizers: which combinations to run.
    start: (x_m, y_m, heading_deg) of the drive in the map frame; None = the simulator's default (near the centre).
    course_deg: when set, every step heads along this course (CCW from east) +- turn_sigma_deg, e.g. a straight
        drive past chosen craters; None = a random walk.
    waypoints: when set, the drive heads for these (x_m, y_m) points in turn (course_deg is then ignored).
    margin_m: the simulated rover turns back towards the centre this far inside the site edge (its sensors
        should not look past the end of the simulated terrain and catalog).
    odometry_drift / heading_noise_deg_per_m: the simulated odometry's 1-sigma errors (fraction of the distance;
        deg per metre driven), also the localizers' motion model.
    stereo_pointing / stereo_pan_deg: how the stereo mast looks (pans in deg CCW from the rover's +x).
        "panorama" (default) = at every step one pair at each pan of ``stereo_pan_deg`` (-30, 0, 30), all fed to
        the localizer before the rover moves on: three times the ground seen per step, independent of the belief
        (docs/benchmarks/onboard.md, round 6). On drives with long steps, spread the pans: the RSIM-like bench drive
        (10 m steps) uses (-60, 0, 60), whose side views keep craters in sight that the forward view passes
        (round 15; on 1 m steps the spread pans did worse). "fixed" = one pair per step at entry k mod len of
        ``stereo_pan_deg`` (``stereo_pan_deg=(0.0,)``: ahead only, the round 1-5 default). "catalog" = one pair
        per step, the localizer turning the mast towards the catalog craters it expects to detect
        (``onboard.Localizer.look_pan``; its pans are ``LocalizerConfig.pointing.pans_deg``, ``stereo_pan_deg``
        is unused); not the default, as it locked onto wrong fixes on held-out drives. Pairs at pans the drive
        did not log are rendered on demand (``pipelines.traverse_frames``).
    lidar_model: the simulated lidar's beam pattern (``sim.rover.LIDAR_MODELS``: "hdl32", the HDL-32E the
        detector was tuned on, or the denser "hdl64"), on the mast the detector expects.
    converged_std_m: the localizer counts as converged from the first step whose own position 1-sigma is at most
        this (m; half the default prior's): ``position_err_p997_converged_m`` is the 3-sigma error from there on,
        which leaves out the start-up steps whose error is the initial draw before any crater was in view.
    """

    steps: int = 30
    step_m: float = 3.0
    turn_sigma_deg: float = 5.0
    seed: int = 2024
    prior_sigma_m: float = 2.0
    prior_sigma_deg: float = 2.0
    sensors: tuple[str, ...] = SENSORS
    localizers: tuple[str, ...] = LOCALIZERS
    start: tuple[float, float, float] | None = None
    course_deg: float | None = None
    waypoints: tuple[tuple[float, float], ...] | None = None
    margin_m: float = 10.0
    odometry_drift: float = 0.02
    heading_noise_deg_per_m: float = 0.2
    stereo_pointing: str = "panorama"
    stereo_pan_deg: tuple[float, ...] = (-30.0, 0.0, 30.0)
    converged_std_m: float = 1.0
    lidar_model: str = "hdl32"

    def __post_init__(self) -> None:
        if set(self.sensors) - set(SENSORS) or set(self.localizers) - set(LOCALIZERS):
            raise ValueError(f"sensors/localizers: choose from {SENSORS} / {LOCALIZERS}")
        if self.steps < 1 or self.step_m <= 0:
            raise ValueError(f"steps/step_m: need >= 1 and > 0, got {self.steps}, {self.step_m}")
        if not self.stereo_pan_deg:
            raise ValueError("stereo_pan_deg: need at least one pan angle")
        if self.stereo_pointing not in POINTING:
            raise ValueError(f"stereo_pointing: expected one of {POINTING}, got {self.stereo_pointing!r}")
        from sim.rover import LIDAR_MODELS
        if self.lidar_model not in LIDAR_MODELS:
            raise ValueError(f"lidar_model: expected one of {sorted(LIDAR_MODELS)}, got {self.lidar_model!r}")


def simulate_drive(site_dir: Path, out_dir: Path, config: TraverseRunConfig) -> pd.DataFrame:
    """Run the simulator's traverse over the site; returns the poses table (true and odometry)."""
    from sim.rover import LidarConfig
    from sim.traverse import TraverseConfig, write_traverse

    lidar = LidarConfig.model(config.lidar_model, mount_height_m=LidarDetectorConfig().sensor_height_m)
    sim_cfg = TraverseConfig(steps=config.steps, step_m=config.step_m, turn_sigma_deg=config.turn_sigma_deg,
                             course_deg=config.course_deg, waypoints=config.waypoints, start=config.start,
                             margin_m=config.margin_m, odometry_drift=config.odometry_drift,
                             heading_noise_deg_per_m=config.heading_noise_deg_per_m, lidar=lidar,
                             stereo_pan_deg=config.stereo_pan_deg)
    logged = tuple(s for s in config.sensors if s == "lidar" or config.stereo_pointing == "fixed")   # else on demand
    return write_traverse(site_dir, out_dir, sim_cfg, sensors=logged, seed=config.seed)


def _prior_sigma(config: TraverseRunConfig) -> tuple[float, float, float]:
    return config.prior_sigma_m, config.prior_sigma_m, float(np.radians(config.prior_sigma_deg))


def initial_belief(poses: pd.DataFrame, config: TraverseRunConfig) -> Pose:
    """The initial pose given to every localizer: the true start plus an error drawn from the prior sigma."""
    draw = np.random.default_rng(config.seed).standard_normal(3) * _prior_sigma(config)
    start = poses.iloc[0]
    return Pose(start.x_m + draw[0], start.y_m + draw[1], float(wrap_angle(start.heading_rad + draw[2])))


def dead_reckoning(poses: pd.DataFrame, start: Pose) -> np.ndarray:
    """(N, 3) poses [x_m, y_m, heading_rad] from integrating the logged odometry from ``start`` (the rover's
    initial belief, so that dead reckoning and the localizers start from the same error)."""
    out = [start]
    for row in poses.iloc[1:].itertuples(index=False):
        out.append(compose(out[-1], row.odom_dx_m, row.odom_dy_m, row.odom_dheading_rad))
    return np.array([p.as_array() for p in out])


def _shots(loc: Localizer, frames: SensorFrames, sensor: str, step: int, odometry: tuple[float, float, float],
           config: TraverseRunConfig) -> list[tuple[tuple[float, float, float], dict[str, Any], float | None]]:
    """The sensor frames of one step as (odometry, ``Localizer.step`` keyword arguments, stereo mast pan deg):
    one frame, or one per pan of a stereo panorama (the odometry on the first, none on the others)."""
    if sensor == "lidar":
        return [(odometry, frames.lidar(step), None)]
    if config.stereo_pointing == "catalog":
        pan = loc.look_pan(odometry)
        return [(odometry, frames.stereo_at(step, pan), pan)]
    if config.stereo_pointing == "panorama":
        return [(odometry if k == 0 else (0.0, 0.0, 0.0), frames.stereo_at(step, pan), pan)
                for k, pan in enumerate(config.stereo_pan_deg)]
    return [(odometry, frames.stereo(step), config.stereo_pan_deg[step % len(config.stereo_pan_deg)])]


def replay(catalog_dir: Path, frames: SensorFrames, poses: pd.DataFrame, sensor: str, estimator: str,
           config: TraverseRunConfig) -> pd.DataFrame:
    """Replay the drive through one ``Localizer``; one row per step with estimate, errors, timing (CPU ms of all the
    step's frames) and the stereo mast pan (deg; chosen by the localizer with ``stereo_pointing`` "catalog"; NaN
    for a panorama, whose frames are counted in ``n_frames``)."""
    loc = Localizer(catalog_dir, initial_belief(poses, config), _prior_sigma(config),
                    localizer_config(config, estimator))
    bound = HeadingBound(catalog_dir, config)
    rows = []
    for row in tqdm(poses.itertuples(index=False), total=len(poses), desc=f"{sensor}/{estimator}", unit="step"):
        odo = (row.odom_dx_m, row.odom_dy_m, row.odom_dheading_rad)
        shots = _shots(loc, frames, sensor, int(row.step), odo, config)
        results = [loc.step(o, **frame) for o, frame, _ in shots]
        est = results[-1].estimate
        detections = CraterDetections.concat([r.detections for r in results])
        used = CraterDetections.concat([r.detections.select(r.used) for r in results])
        truth = Pose(row.x_m, row.y_m, row.heading_rad)
        err = np.array([est.pose.x - row.x_m, est.pose.y - row.y_m])
        heading_bound_deg, n_unexplained = bound.step(truth, odo, used)
        rows.append({"step": int(row.step), "x_m": est.pose.x, "y_m": est.pose.y, "heading_rad": est.pose.heading,
                     "heading_std_deg": float(np.degrees(np.sqrt(est.cov[2, 2]))),
                     "position_std_m": est.position_std_m,
                     "position_nees": float(err @ np.linalg.solve(est.cov[:2, :2], err)),
                     "n_used_unexplained": n_unexplained,
                     "status": est.status, "n_frames": len(shots), "n_detections": len(detections),
                     "n_used": len(used), "n_matched": est.n_matched,
                     "n_guided": int(np.sum(detections.catalog_id >= 0)),
                     "cycle_ms": float(sum(r.cycle_ms for r in results)),
                     "window_reloaded": any(r.window_reloaded for r in results),
                     "recovered": any(r.recovered for r in results), "widened": any(r.widened for r in results),
                     "tile_reads": loc.tiles.reads, "tiles_held": len(loc.tiles.tile_ids),
                     "heading_bound_3sigma_deg": heading_bound_deg,
                     "pan_deg": shots[0][2] if len(shots) == 1 else float("nan"),
                     "position_err_m": float(np.hypot(err[0], err[1])),
                     "heading_err_deg": float(np.degrees(abs(wrap_angle(est.pose.heading - row.heading_rad))))})
    return pd.DataFrame(rows)


def localizer_config(config: TraverseRunConfig, estimator: str) -> LocalizerConfig:
    """The onboard settings of one replay: the drive's seed and odometry noise model."""
    return LocalizerConfig(estimator=estimator, seed=config.seed, odometry_noise=config.odometry_drift,
                           heading_noise_deg_per_m=config.heading_noise_deg_per_m)


class HeadingBound:
    """Posterior Cramer-Rao bound of heading along the true path (evaluation only: it uses the true poses).

    The used detections of a step are placed with the true pose and matched to the nearest catalog crater within
    ``match_m``; each match informs with sigma = hypot(detection sigma, catalog sigma) (reported values).
    """

    match_m = 2.0
    default_sigma_m = GateConfig.default_sigma_m      # for detections without a sigma, as the onboard gate

    def __init__(self, catalog_dir: Path, config: TraverseRunConfig) -> None:
        from scipy.spatial import cKDTree

        self.cat = read_craters(catalog_dir)
        self.tree = cKDTree(np.column_stack([self.cat["x"], self.cat["y"]])) if len(self.cat["x"]) else None
        motion = MotionNoise(translation_rel=config.odometry_drift,
                             heading_per_m=float(np.radians(config.heading_noise_deg_per_m)),
                             heading_rel=config.odometry_drift)
        self.crb = PosteriorCRB(np.diag(np.square(_prior_sigma(config))), motion)
        self.prev: Pose | None = None

    def step(self, truth: Pose, odometry: tuple[float, float, float], used: Any) -> tuple[float, int]:
        """Advance by one step (odometry from the previous true pose, then the used detections); returns the
        3-sigma heading bound (deg) and how many used detections lie on no catalog crater (none within
        ``match_m``) when placed with the true pose."""
        if self.prev is not None:
            self.crb.predict(self.prev, *odometry)
        self.prev = truth
        if not len(used) or self.tree is None:
            dist, j = np.full(len(used), np.inf), np.zeros(len(used), dtype=int)
        else:
            dist, j = self.tree.query(rover_to_map(truth, np.column_stack([used.x_forward_m, used.y_left_m])))
        ok = dist < self.match_m
        if ok.any():
            sigma = np.hypot(np.nan_to_num(used.sigma_m[ok], nan=self.default_sigma_m), self.cat["sigma"][j[ok]])
            self.crb.update(truth, np.column_stack([self.cat["x"][j[ok]], self.cat["y"][j[ok]]]), sigma)
        return float(3.0 * np.degrees(np.sqrt(self.crb.cov[2, 2]))), int(np.count_nonzero(~ok))


def path_metrics(poses: pd.DataFrame, run: pd.DataFrame, dr: np.ndarray, config: TraverseRunConfig
                 ) -> dict[str, float | None]:
    """The summary metrics of one replay against the dead-reckoning poses ``dr`` (see the module docstring);
    the after-fix and converged values are None when the estimator never reached its fix / convergence."""
    dist = float(np.sum(np.hypot(np.diff(poses.x_m), np.diff(poses.y_m))))
    last = poses.iloc[-1]
    fixed = np.flatnonzero(run.heading_std_deg.to_numpy() <= 0.5 * config.prior_sigma_deg)
    fix_step = int(fixed[0]) if len(fixed) else len(run)
    after = run.iloc[fix_step:]
    converged = np.flatnonzero(run.position_std_m.to_numpy() <= config.converged_std_m)
    converged_step = int(converged[0]) if len(converged) else len(run)
    settled = run.position_err_m.iloc[converged_step:]
    return {"position_err_median_m": float(np.median(run.position_err_m)),
            "position_err_p997_m": float(np.percentile(run.position_err_m, 99.7)),
            "heading_err_p997_deg": float(np.percentile(run.heading_err_deg, 99.7)),
            "heading_err_median_deg": float(np.median(run.heading_err_deg)),
            "position_err_final_m": float(run.position_err_m.iloc[-1]),
            "dead_reckoning_final_m": float(np.hypot(dr[-1, 0] - last.x_m, dr[-1, 1] - last.y_m)),
            "distance_m": dist, "cycle_ms_median": float(np.median(run.cycle_ms)),
            "cycle_ms_per_frame_median": float(np.median(run.cycle_ms / run.n_frames)),
            "fix_step": fix_step,
            "position_err_p997_after_fix_m": float(np.percentile(after.position_err_m, 99.7)) if len(after) else None,
            "heading_err_p997_after_fix_deg": float(np.percentile(after.heading_err_deg, 99.7)) if len(after) else None,
            "converged_step": converged_step,
            "position_err_p997_converged_m": float(np.percentile(settled, 99.7)) if len(settled) else None,
            "heading_bound_3sigma_median_deg": float(np.median(run.heading_bound_3sigma_deg)),
            "detections_per_step": float(run.n_detections.mean()),
            "used_per_step": float(run.n_used.mean()),
            "lost_fraction": float(np.mean(run.status == "lost")),
            "recoveries": int(run.recovered.sum()), "window_reloads": int(run.window_reloaded.sum()),
            "tile_reads": int(run.tile_reads.iloc[-1]), "tiles_held_max": int(run.tiles_held.max())}


def plot_traverse(poses: pd.DataFrame, runs: dict[str, pd.DataFrame], dr: np.ndarray, catalog_dir: Path,
                  path: Path) -> None:
    """Map view: catalog craters, true path, dead reckoning, every localizer's estimates and, for the first stereo
    run that turned its mast, the view axis at every step."""
    pad = 40.0
    bbox = (poses.x_m.min() - pad, poses.y_m.min() - pad, poses.x_m.max() + pad, poses.y_m.max() + pad)
    cat = read_craters(catalog_dir, bbox)
    fig, ax = plt.subplots(figsize=(8, 8))
    for x, y, d in zip(cat["x"], cat["y"], cat["diameter"]):
        ax.add_patch(plt.Circle((x, y), d / 2, fill=False, color="0.6", lw=0.6))
    ax.plot(poses.x_m, poses.y_m, "k-", lw=2, label="truth")
    ax.plot(dr[:, 0], dr[:, 1], "k--", lw=1, label="dead reckoning")
    for name, run in runs.items():
        ax.plot(run.x_m, run.y_m, "-", lw=1, label=name)
    looks = next((run for name, run in runs.items()
                  if name.startswith("stereo/") and run.pan_deg.fillna(0.0).ne(0.0).any()), None)
    if looks is not None:       # where the first stereo run turned the mast: 12 m rays from its estimates
        look = looks.heading_rad + np.radians(looks.pan_deg.fillna(0.0))
        segments = np.stack([np.column_stack([looks.x_m, looks.y_m]),
                             np.column_stack([looks.x_m + 12.0 * np.cos(look), looks.y_m + 12.0 * np.sin(look)])], 1)
        ax.add_collection(LineCollection(segments, colors="tab:purple", lw=0.6, alpha=0.5,
                                         label="stereo mast view axis"))
    ax.set_xlim(bbox[0], bbox[2])
    ax.set_ylim(bbox[1], bbox[3])
    ax.set_aspect("equal")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_title(f"closed-loop traverse against the built catalog ({len(cat['x'])} craters shown)")
    ax.legend(loc="best", fontsize=8)
    save_png(fig, path)


def plot_errors(poses: pd.DataFrame, runs: dict[str, pd.DataFrame], dr: np.ndarray, path: Path) -> None:
    """Position error vs distance driven for every localizer, with the dead-reckoning error line."""
    dist = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(poses.x_m), np.diff(poses.y_m)))])
    fig, ax = plt.subplots(figsize=(9, 5))
    ax.plot(dist, np.hypot(dr[:, 0] - poses.x_m, dr[:, 1] - poses.y_m), "k--", label="dead reckoning")
    for name, run in runs.items():
        ax.plot(dist[: len(run)], run.position_err_m, label=name)
    ax.set_xlabel("distance driven (m)")
    ax.set_ylabel("position error (m)")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("position error vs distance")
    save_png(fig, path)


def check_built(site_name: str, build_root: Path = BUILD_ROOT) -> None:
    """Raise FileNotFoundError naming the missing file when the site or its catalog has not been built."""
    for need in (build_root / site_name / "site" / "site.json", build_root / site_name / "catalog" / "manifest.json"):
        if not need.is_file():
            raise FileNotFoundError(f"{need}: missing; build the site first with `make map SITE={site_name}`")


def run_traverse(site_name: str, config: TraverseRunConfig = TraverseRunConfig(),
                 build_root: Path = BUILD_ROOT, out_dir: Path | None = None) -> dict[str, Any]:
    """Simulate and replay the closed-loop traverse of ``build_root/site_name``; returns the summary dict.

    Outputs go to ``out_dir`` (default ``build_root/site_name/traverse``).
    Raises FileNotFoundError when the site or its catalog has not been built (``make map SITE=name``).
    """
    check_built(site_name, build_root)
    site_dir = build_root / site_name / "site"
    catalog_dir = build_root / site_name / "catalog"
    out_dir = out_dir if out_dir is not None else build_root / site_name / "traverse"
    sim_dir = out_dir / "sim"
    poses = simulate_drive(site_dir, sim_dir, config)
    frames = SensorFrames(site_dir, sim_dir, poses, config.seed)
    dr = dead_reckoning(poses, initial_belief(poses, config))
    summary: dict[str, Any] = {"site": site_name, "config": dataclasses.asdict(config)}
    runs: dict[str, pd.DataFrame] = {}
    for sensor in config.sensors:
        summary[sensor] = {}
        for estimator in config.localizers:
            run = replay(catalog_dir, frames, poses, sensor, estimator, config)
            runs[f"{sensor}/{estimator}"] = run
            summary[sensor][estimator] = path_metrics(poses, run, dr, config)
            with atomic_path(out_dir / f"steps_{sensor}_{estimator}.csv") as tmp:
                run.to_csv(tmp, index=False)
    if frames.rendered:
        log.info("%d stereo pairs rendered at the pans the localizers chose", frames.rendered)
    plot_traverse(poses, runs, dr, catalog_dir, out_dir / "traverse.png")
    plot_errors(poses, runs, dr, out_dir / "error_vs_distance.png")
    write_text_atomic(out_dir / "summary.json", json.dumps(summary, indent=2))
    return summary


def format_traverse_table(summary: dict[str, Any]) -> str:
    """Render the traverse summary (per sensor, per localizer) as a fixed-width text table."""
    header = (f"{'sensor':<8} {'localizer':<11} {'median m':>9} {'3-sigma m':>10} {'head 3s deg':>12} "
              f"{'after fix':>10} {'bound':>6} {'3s conv m':>10} {'dead-reck m':>12} {'dist m':>8} {'cycle ms':>9}")
    rows = [header, "-" * len(header)]
    def num(value: float | None, width: int) -> str:
        return f"{value:>{width}.2f}" if value is not None else f"{'-':>{width}}"

    for sensor in ("lidar", "stereo"):
        for localizer, m in (summary.get(sensor) or {}).items():
            if not isinstance(m, dict) or "position_err_median_m" not in m:
                continue
            rows.append(f"{sensor:<8} {localizer:<11} {m['position_err_median_m']:>9.2f} "
                        f"{m['position_err_p997_m']:>10.2f} {m['heading_err_p997_deg']:>12.2f} "
                        f"{num(m.get('heading_err_p997_after_fix_deg'), 10)} "
                        f"{num(m.get('heading_bound_3sigma_median_deg'), 6)} "
                        f"{num(m.get('position_err_p997_converged_m'), 10)} "
                        f"{m['dead_reckoning_final_m']:>12.2f} {m['distance_m']:>8.0f} {m['cycle_ms_median']:>9.1f}")
    rows.append("head 3s = 3-sigma (p99.7) heading error over all steps; after fix = from the first step whose heading "
                "1-sigma halved; bound = median 3-sigma posterior Cramer-Rao bound of heading (deg); 3s conv = "
                "3-sigma position error from the first step whose position 1-sigma <= converged_std_m")
    return "\n".join(rows)


def parse_angles(option: str, text: str) -> tuple[float, ...]:
    """Comma-separated angles (deg) of a CLI option; ValueError naming the option when one is not a number."""
    try:
        return tuple(float(a) for a in text.split(",") if a.strip())
    except ValueError:
        raise ValueError(f"{option}: expected comma-separated angles in degrees, got {text!r}") from None


def main(argv: list[str] | None = None) -> int:
    """CLI entry: run the traverse of ``--site`` and print the final error table."""
    parser = argparse.ArgumentParser(prog="python -m pipelines.traverse", description=__doc__.splitlines()[0])
    parser.add_argument("--site", default="demo", help="site name under build/ (default: demo)")
    parser.add_argument("--steps", type=int, default=TraverseRunConfig.steps)
    parser.add_argument("--step-m", type=float, default=TraverseRunConfig.step_m)
    parser.add_argument("--seed", type=int, default=TraverseRunConfig.seed)
    parser.add_argument("--heading-noise-deg-per-m", type=float, default=TraverseRunConfig.heading_noise_deg_per_m,
                        help="odometry heading error, 1-sigma deg per metre (default: %(default)s, wheel odometry)")
    parser.add_argument("--sensors", default=",".join(SENSORS), help="comma list of lidar,stereo")
    parser.add_argument("--stereo-pan-deg", default=",".join(f"{p:g}" for p in TraverseRunConfig.stereo_pan_deg),
                        help="comma list of stereo mast pans, deg CCW: all of them at each step (panorama) or one "
                             "per step in turn (fixed; --stereo-pan-deg 0 = ahead only) (default: %(default)s)")
    parser.add_argument("--stereo-pointing", choices=POINTING, default=TraverseRunConfig.stereo_pointing,
                        help="panorama: one pair at every --stereo-pan-deg pan at each step; fixed: the "
                             "--stereo-pan-deg cycle; catalog: each localizer turns the mast towards the catalog "
                             "craters it expects to detect (default: %(default)s)")
    parser.add_argument("--lidar", default=TraverseRunConfig.lidar_model,
                        help="simulated lidar beam pattern, hdl32 (the HDL-32E) or hdl64 (default: %(default)s)")
    parser.add_argument("--build-root", type=Path, default=BUILD_ROOT)
    parser.add_argument("--out-dir", type=Path, default=None, help="default: BUILD_ROOT/SITE/traverse")
    args = parser.parse_args(argv)
    configure_logging()

    def job() -> None:
        config = TraverseRunConfig(steps=args.steps, step_m=args.step_m, seed=args.seed,
                                   heading_noise_deg_per_m=args.heading_noise_deg_per_m,
                                   sensors=tuple(s for s in args.sensors.split(",") if s),
                                   stereo_pan_deg=parse_angles("--stereo-pan-deg", args.stereo_pan_deg),
                                   stereo_pointing=args.stereo_pointing, lidar_model=args.lidar)
        out_dir = args.out_dir or args.build_root / args.site / "traverse"
        print(format_traverse_table(run_traverse(args.site, config, args.build_root, out_dir)))
        print(f"wrote {out_dir}/summary.json, traverse.png, error_vs_distance.png")

    return run_job(job)


if __name__ == "__main__":
    sys.exit(main())
