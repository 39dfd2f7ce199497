"""``make bench-onboard``: the onboard crater detectors' KPP table, like the seed paper's.

For each sensor (lidar, stereo), crater diameter (5, 10, 15, 20 m) and near-rim range (5-25 m), a crater of that
size is stamped at the centre of a freshly generated synthetic patch (natural crater population, roughness and
boulders around it) and the rover is placed facing it from several approach azimuths. The blind detector runs on
the simulated scan or stereo pair; the table gives the detection probability Pd, the 3-sigma (99.7th percentile)
centre and diameter errors of the detections, and the false alarms per scan (detections matching no crater of the
truth table). The paper's three stereo failure cases are measured separately. Seeds 1000+ were never used for
tuning. Writes ``build/bench/onboard_kpp.json``.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from tqdm import tqdm

from catalog.atomic import write_text_atomic
from onboard.detect import CraterDetections, detect_lidar, detect_stereo
from onboard.geometry import Pose, map_to_rover
from sim.craters import Morphology, ProfileBank, stamp_crater
from sim.rover import LidarConfig, StereoConfig, lidar_scan, stereo_pair
from sim.terrain import Terrain, TerrainConfig, make_terrain

log = logging.getLogger("pipelines.bench.onboard")

OUT_JSON = Path("build/bench/onboard_kpp.json")


@dataclass(frozen=True)
class KppConfig:
    """The KPP sweep (metres and degrees).

    target_degradation: degradation of the stamped crater (0 fresh .. 1 flat; 0.3 gives depth/D = 0.155).
    approach_deg: azimuths (map frame, CCW from +x) from which the rover looks at the crater.
    seeds: terrain seeds per sensor (held out: tuning used seeds < 100).
    patch_m / res_m: side and pixel of the synthetic patch around the crater.
    match_frac / match_min_m: a detection matches a crater when its centre is within max(match_min_m,
        match_frac * D) and its diameter within 50 %.
    fa_min_diameter_m: detections explained by truth craters down to this size are not false alarms.
    sun_azimuth_deg / sun_incidence_deg: illumination of the stereo images.
    """

    diameters_m: tuple[float, ...] = (5.0, 10.0, 15.0, 20.0)
    near_rim_ranges_m: tuple[float, ...] = (5.0, 10.0, 15.0, 20.0, 25.0)
    target_degradation: float = 0.3
    approach_deg: tuple[float, ...] = (0.0, 90.0, 180.0, 270.0)
    seeds: dict[str, tuple[int, ...]] = field(default_factory=lambda: {"lidar": (1000, 1001), "stereo": (1000,)})
    patch_m: float = 150.0
    res_m: float = 0.2
    match_frac: float = 0.25
    match_min_m: float = 1.0
    fa_min_diameter_m: float = 2.0
    sun_azimuth_deg: float = 135.0
    sun_incidence_deg: float = 60.0


def patch_with_crater(seed: int, diameter_m: float, config: KppConfig) -> Terrain:
    """A synthetic patch with a crater of ``diameter_m`` stamped (youngest) at the map origin."""
    terrain = make_terrain(TerrainConfig(size_m=config.patch_m, res_m=config.res_m), seed=seed)
    morph = Morphology()
    deg = config.target_degradation
    depth, rim = float(morph.depth_ratio(deg)) * diameter_m, float(morph.rim_ratio(deg)) * diameter_m
    col, row = terrain.map_to_pixel(0.0, 0.0)
    res = terrain.res_m
    # the finished height field is in metres, so heights are passed in metres and sizes in pixels
    stamp_crater(terrain.height, terrain.albedo, ProfileBank(morph), float(col), float(row), diameter_m / res,
                 depth, rim, deg, float(morph.floor_fraction(diameter_m)),
                 morph.albedo_boost * (1.0 - deg) ** 2)
    old = terrain.craters
    erased = np.hypot(old.x_m, old.y_m) < 0.5 * diameter_m          # older craters inside the new cavity
    target = pd.DataFrame([{"crater_id": -1, "x_m": 0.0, "y_m": 0.0, "diameter_m": diameter_m, "depth_m": depth,
                            "rim_height_m": rim, "degradation": deg, "age": 0.0}])
    return dataclasses.replace(terrain, craters=pd.concat([old[~erased], target], ignore_index=True))


def match(dets: CraterDetections, xy: np.ndarray, diameter: np.ndarray, config: KppConfig) -> np.ndarray:
    """For each detection, the index of the truth crater (rover-frame ``xy``, ``diameter``) it matches, or -1."""
    out = np.full(len(dets), -1)
    for k in range(len(dets)):
        d = np.hypot(xy[:, 0] - dets.x_forward_m[k], xy[:, 1] - dets.y_left_m[k])
        ok = (d <= np.maximum(config.match_min_m, config.match_frac * diameter)) & \
             (np.abs(dets.diameter_m[k] - diameter) <= 0.5 * diameter)
        if ok.any():
            out[k] = int(np.flatnonzero(ok)[np.argmin(d[ok])])
    return out


def _detect(sensor: str, terrain: Terrain, pose: Pose, seed: int, config: KppConfig) -> tuple[CraterDetections, float]:
    """Simulate the sensor at ``pose`` and run the blind detector; returns detections and the detection's CPU time
    (s, this process: the cost on one core whatever the load of the shared machine)."""
    if sensor == "lidar":
        pts = lidar_scan(terrain, pose, LidarConfig(), seed=seed)
        t0 = time.process_time()
        return detect_lidar(pts), time.process_time() - t0
    left, right, calib = stereo_pair(terrain, pose, StereoConfig(), config.sun_azimuth_deg, config.sun_incidence_deg,
                                     seed=seed)
    t0 = time.process_time()
    return detect_stereo(left, right, calib), time.process_time() - t0


def evaluate_view(sensor: str, terrain: Terrain, pose: Pose, seed: int, config: KppConfig) -> dict[str, Any]:
    """Detect from ``pose`` and score against the truth: target found, its errors, false alarms, time."""
    dets, dt = _detect(sensor, terrain, pose, seed, config)
    cr = terrain.craters
    xy = map_to_rover(pose, cr[["x_m", "y_m"]].to_numpy())
    diam = cr["diameter_m"].to_numpy()
    m = match(dets, xy, diam, config)
    target = int(np.flatnonzero(cr["crater_id"].to_numpy() == -1)[0])
    hit = np.flatnonzero(m == target)
    row: dict[str, Any] = {"detected": bool(len(hit)), "n_dets": len(dets), "detect_s": dt,
                           "false_alarms": int(np.sum((m < 0) | (diam[np.maximum(m, 0)] < config.fa_min_diameter_m)))}
    if len(hit):
        k = int(hit[0])
        row["pos_err_m"] = float(np.hypot(dets.x_forward_m[k] - xy[target, 0], dets.y_left_m[k] - xy[target, 1]))
        row["diam_err_m"] = float(abs(dets.diameter_m[k] - diam[target]))
    return row


def view_pose(diameter_m: float, near_rim_m: float, approach_deg: float, yaw_offset_deg: float = 0.0) -> Pose:
    """Rover pose whose near-rim distance to the crater at the origin is ``near_rim_m``, looking at it."""
    a = np.radians(approach_deg)
    d = near_rim_m + 0.5 * diameter_m
    return Pose(-d * np.cos(a), -d * np.sin(a), float(a + np.radians(yaw_offset_deg)))


def _p997(values: list[float]) -> float | None:
    return float(np.percentile(values, 99.7)) if values else None


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Pd, 3-sigma errors, false alarms per scan and median detection time over a list of views."""
    pos = [r["pos_err_m"] for r in rows if r["detected"]]
    dia = [r["diam_err_m"] for r in rows if r["detected"]]
    return {"n": len(rows), "pd": float(np.mean([r["detected"] for r in rows])) if rows else None,
            "pos_err_p997_m": _p997(pos), "diam_err_p997_m": _p997(dia),
            "pos_err_median_m": float(np.median(pos)) if pos else None,
            "fa_per_scan": float(np.mean([r["false_alarms"] for r in rows])) if rows else None,
            "detect_ms_median": 1e3 * float(np.median([r["detect_s"] for r in rows])) if rows else None}


def run_kpp(sensors: tuple[str, ...], config: KppConfig) -> dict[str, Any]:
    """The KPP sweep per sensor: cells keyed 'D=..,r=..' plus the per-sensor totals."""
    out: dict[str, Any] = {}
    for sensor in sensors:
        cells: dict[tuple[float, float], list[dict[str, Any]]] = {}
        jobs = [(s, d, a) for s in config.seeds[sensor] for d in config.diameters_m for a in config.approach_deg]
        for seed, diameter, approach in tqdm(jobs, desc=f"kpp {sensor}", unit="patch"):
            terrain = patch_with_crater(seed + int(diameter) * 7 + int(approach), diameter, config)
            for rng in config.near_rim_ranges_m:
                pose = view_pose(diameter, rng, approach)
                cells.setdefault((diameter, rng), []).append(
                    evaluate_view(sensor, terrain, pose, seed * 1009 + int(rng), config))
        out[sensor] = {"cells": {f"D={d:g},r={r:g}": summarise(v) for (d, r), v in sorted(cells.items())},
                       "all": summarise([x for v in cells.values() for x in v]),
                       "target_5_10m_within_15m": summarise([x for (d, r), v in cells.items()
                                                             if d <= 10 and r <= 15 for x in v])}
    return out


def run_stereo_failure_cases(config: KppConfig) -> dict[str, Any]:
    """The paper's stereo failure cases, each over the approach azimuths of the first stereo seed.

    partly_outside_fov: the crater centre sits on the image edge (yaw offset = half the horizontal FOV).
    near_rim_not_visible: the near rim is closer than the bottom of the image (2 m for the PCAM-like mast).
    fills_image: a 20 m crater seen from 3 m, so its back wall fills the view.
    """
    half_fov = 0.5 * StereoConfig().hfov_deg
    cases = {"partly_outside_fov": (10.0, 10.0, half_fov), "near_rim_not_visible": (10.0, 2.0, 0.0),
             "fills_image": (20.0, 3.0, 0.0)}
    seed = config.seeds["stereo"][0]
    out = {}
    for name, (diameter, rng, yaw) in cases.items():
        rows = []
        for approach in config.approach_deg:
            terrain = patch_with_crater(seed + 500 + int(approach), diameter, config)
            rows.append(evaluate_view("stereo", terrain, view_pose(diameter, rng, approach, yaw), seed, config))
        out[name] = {"diameter_m": diameter, "near_rim_m": rng, "yaw_offset_deg": yaw, **summarise(rows)}
    return out


def _fmt(v: float | None, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def format_tables(result: dict[str, Any], config: KppConfig) -> str:
    """Fixed-width text tables: Pd and 3-sigma errors per (D, near-rim range) for each sensor."""
    lines = []
    for sensor, res in result["kpp"].items():
        lines.append(f"\n{sensor}: Pd / 3-sigma centre error m / 3-sigma diameter error m (n per cell "
                     f"{res['cells'][next(iter(res['cells']))]['n']})")
        lines.append("D m  " + "".join(f"{f'r={r:g} m':>20}" for r in config.near_rim_ranges_m))
        for d in config.diameters_m:
            cells = [res["cells"][f"D={d:g},r={r:g}"] for r in config.near_rim_ranges_m]
            lines.append(f"{d:<5g}" + "".join(
                f"{_fmt(c['pd'], '.2f'):>8} {_fmt(c['pos_err_p997_m'], '.2f'):>5} {_fmt(c['diam_err_p997_m'], '.2f'):>5}"
                for c in cells))
        t, a = res["target_5_10m_within_15m"], res["all"]
        lines.append(f"5-10 m craters within 15 m: Pd {_fmt(t['pd'], '.2f')}, 3-sigma centre "
                     f"{_fmt(t['pos_err_p997_m'], '.2f')} m, diameter {_fmt(t['diam_err_p997_m'], '.2f')} m; "
                     f"false alarms per scan {_fmt(a['fa_per_scan'], '.2f')}; detection "
                     f"{_fmt(a['detect_ms_median'], '.0f')} ms median")
    if "stereo_failure_cases" in result:
        lines.append("\nstereo failure cases: Pd / 3-sigma centre error m / false alarms per scan")
        for name, c in result["stereo_failure_cases"].items():
            lines.append(f"  {name:<22} D={c['diameter_m']:g} m near rim {c['near_rim_m']:g} m: Pd "
                         f"{_fmt(c['pd'], '.2f')}, centre {_fmt(c['pos_err_p997_m'], '.2f')} m, "
                         f"FA {_fmt(c['fa_per_scan'], '.2f')}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the KPP sweep (and the stereo failure cases), print the tables, write the JSON."""
    parser = argparse.ArgumentParser(prog="python -m pipelines.bench.onboard", description=__doc__.splitlines()[0])
    parser.add_argument("--sensors", default="lidar,stereo", help="comma list of lidar,stereo")
    parser.add_argument("--quick", action="store_true", help="one seed and two approach azimuths per sensor")
    parser.add_argument("--out", type=Path, default=OUT_JSON)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    sensors = tuple(s for s in args.sensors.split(",") if s)
    if set(sensors) - {"lidar", "stereo"}:
        print(f"--sensors: expected lidar and/or stereo, got {args.sensors}", file=sys.stderr)
        return 2
    config = KppConfig()
    if args.quick:
        config = dataclasses.replace(config, approach_deg=(0.0, 180.0),
                                     seeds={k: v[:1] for k, v in config.seeds.items()})
    t0 = time.perf_counter()
    result: dict[str, Any] = {"config": dataclasses.asdict(config), "kpp": run_kpp(sensors, config)}
    if "stereo" in sensors:
        result["stereo_failure_cases"] = run_stereo_failure_cases(config)
    result["wall_s"] = time.perf_counter() - t0
    print(format_tables(result, config))
    write_text_atomic(args.out, json.dumps(result, indent=2))
    print(f"\nwrote {args.out} in {result['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
