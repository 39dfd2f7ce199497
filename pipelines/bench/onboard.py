"""``make bench-onboard``: the onboard crater detectors' KPP table, like the seed paper's.

For each sensor (lidar, stereo), crater diameter (5, 10, 15, 20 m) and near-rim range (5-25 m), a crater of that
size is stamped at the centre of a freshly generated synthetic patch (natural crater population, roughness and
boulders around it) and the rover is placed facing it from several approach azimuths. The blind detector runs on
the simulated scan or stereo pair; the table gives the detection probability Pd, the 3-sigma (99.7th percentile)
centre and diameter errors of the detections, and the false alarms per scan (detections matching no crater of the
truth table). Each view is also run in prior-guided mode (truth catalog, pose belief ~1 m / 1 deg off), the paper's key
finding. The paper's three stereo failure cases are measured separately.

Besides Pd over all views, Pd is given over the views where the sensor sees the target's bowl at all (``visible``:
at least ``visible_min_returns`` sensor returns inside the bowl and clearly below the plain around it, judged on the
simulator's truth DEM); a crater whose interior is hidden behind its near rim or between two far lidar rings has no
depression to detect.

Report seeds (3000+) were never used for tuning; ``--tune`` runs the tuning seeds instead (the only ones any
detector parameter was chosen on). The simulated lidar is mounted at the detector's mast height (1.8 m).
``--quick`` runs one seed and two azimuths (a smoke run). ``--lidar hdl64`` simulates a denser lidar than the HDL-32E
(``sim.rover.LIDAR_MODELS``; the detector is unchanged). Writes ``build/bench/onboard_kpp.json`` and
``onboard_kpp.png`` (Pd against range, ``pipelines.bench.onboard_plots``).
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
from onboard import CraterMap
from onboard.detect import (CatalogPrior, CraterDetections, LidarDetectorConfig, StereoCalibration, detect_lidar,
                            detect_stereo, stereo_cloud)
from onboard.geometry import Pose, map_to_rover, rover_to_map
from pipelines.bench.onboard_plots import plot_kpp
from sim.craters import Morphology, ProfileBank, stamp_crater
from sim.rover import LIDAR_MODELS, LidarConfig, StereoConfig, lidar_scan, stereo_pair
from sim.terrain import Terrain, TerrainConfig, make_terrain

log = logging.getLogger("pipelines.bench.onboard")

OUT_JSON = Path("build/bench/onboard_kpp.json")
TARGET_ID = 999_999     # crater_id of the stamped target crater in the truth table


@dataclass(frozen=True)
class KppConfig:
    """The KPP sweep (metres and degrees).

    target_degradation: degradation of the stamped crater (0 fresh .. 1 flat; 0.3 gives depth/D = 0.155).
    approach_deg: azimuths (map frame, CCW from +x) from which the rover looks at the crater.
    seeds: report terrain seeds per sensor (held out: never used for tuning); 3 lidar / 2 stereo seeds x 4
        azimuths = 12 / 8 views per cell.
    tuning_seeds: the seeds detector parameters were tuned on (``--tune``; earlier rounds also used 6-11, 1000
        and 2000-2001); disjoint from ``seeds``.
    patch_m / res_m: side and pixel of the synthetic patch around the crater.
    match_frac / match_min_m: a detection matches a crater when its centre is within max(match_min_m,
        match_frac * D) and its diameter within 50 %.
    fa_min_diameter_m: detections explained by truth craters down to this size are not false alarms.
    sun_azimuth_deg / sun_incidence_deg: illumination of the stereo images.
    belief_error: (dx m, dy m, dheading deg) error of the pose belief given to the prior-guided runs, whose
        catalog is the truth table (D >= 3 m).
    visible_min_returns / visible_radius_frac / visible_depth_frac: the target's bowl counts as visible when at
        least visible_min_returns sensor returns lie within visible_radius_frac * R of its centre and at least
        visible_depth_frac * its depth below the plain around it (median truth height 1.5-3 R from the centre).
    lidar_model: beam pattern of the simulated lidar (``sim.rover.LIDAR_MODELS``; "hdl32", the HDL-32E the
        detector was tuned on); it sits where the detector expects it, on the mast (the sim's own default
        mount is 1.0 m).
    """

    diameters_m: tuple[float, ...] = (5.0, 10.0, 15.0, 20.0)
    near_rim_ranges_m: tuple[float, ...] = (5.0, 10.0, 15.0, 20.0, 25.0)
    target_degradation: float = 0.3
    approach_deg: tuple[float, ...] = (0.0, 90.0, 180.0, 270.0)
    seeds: dict[str, tuple[int, ...]] = field(default_factory=lambda: {"lidar": (3000, 3001, 3002),
                                                                       "stereo": (3000, 3001)})
    tuning_seeds: dict[str, tuple[int, ...]] = field(default_factory=lambda: {"lidar": (0, 1, 2, 3, 4, 5),
                                                                              "stereo": (0, 1, 2)})
    patch_m: float = 150.0
    res_m: float = 0.2
    match_frac: float = 0.25
    match_min_m: float = 1.0
    fa_min_diameter_m: float = 2.0
    sun_azimuth_deg: float = 135.0
    sun_incidence_deg: float = 60.0
    belief_error: tuple[float, float, float] = (0.7, -0.7, 1.0)
    visible_min_returns: int = 5
    visible_radius_frac: float = 0.9
    visible_depth_frac: float = 0.1
    lidar_model: str = "hdl32"

    def lidar(self) -> LidarConfig:
        """The simulated lidar: ``lidar_model`` at the detector's mast height."""
        return LidarConfig.model(self.lidar_model, mount_height_m=LidarDetectorConfig().sensor_height_m)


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
    target = pd.DataFrame([{"crater_id": TARGET_ID, "x_m": 0.0, "y_m": 0.0, "diameter_m": diameter_m, "depth_m": depth,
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


def _truth_prior(terrain: Terrain, pose: Pose, config: KppConfig) -> CatalogPrior:
    """A catalog prior from the truth table (D >= 3 m) and a belief offset from ``pose`` by ``config.belief_error``."""
    cr = terrain.craters[terrain.craters.diameter_m >= 3.0]
    dx, dy, dh = config.belief_error
    belief = Pose(pose.x + dx, pose.y + dy, pose.heading + np.radians(dh))
    return CatalogPrior(CraterMap(cr.x_m, cr.y_m, cr.diameter_m, ids=cr.crater_id), belief, float(np.hypot(dx, dy)))


def bowl_returns(points: np.ndarray, terrain: Terrain, pose: Pose, config: KppConfig) -> int:
    """How many sensor returns ``points`` (N, 3, rover frame, m) lie inside the target's bowl and clearly below the
    plain around it (see ``KppConfig.visible_*``), judged on the truth DEM."""
    t = terrain.craters[terrain.craters.crater_id == TARGET_ID].iloc[0]
    radius = 0.5 * float(t.diameter_m)
    ang, rad = np.meshgrid(np.linspace(0.0, 2.0 * np.pi, 72, endpoint=False), radius * np.linspace(1.5, 3.0, 4))
    plain = float(np.median(terrain.height_at(t.x_m + rad * np.cos(ang), t.y_m + rad * np.sin(ang))))
    pts = np.asarray(points, float).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    xy = rover_to_map(pose, pts[:, :2])
    z = pts[:, 2] + float(terrain.height_at(pose.x, pose.y))
    inside = np.hypot(xy[:, 0] - t.x_m, xy[:, 1] - t.y_m) < config.visible_radius_frac * radius
    return int(np.sum(inside & (z < plain - config.visible_depth_frac * float(t.depth_m))))


def _detect(sensor: str, terrain: Terrain, pose: Pose, seed: int, config: KppConfig
            ) -> tuple[dict[str, tuple[CraterDetections, float]], np.ndarray]:
    """Simulate the sensor at ``pose``; run the blind and the prior-guided detector on the same data.

    Returns {mode: (detections, CPU seconds of the detection in this process, i.e. the cost on one core)} and the
    sensor's point cloud (rover frame, m; the lidar returns or the stereo pair's triangulated SGBM cloud).
    """
    if sensor == "lidar":
        pts = lidar_scan(terrain, pose, config.lidar(), seed=seed)
        run = lambda prior: detect_lidar(pts, prior=prior)  # noqa: E731
    else:
        left, right, calib = stereo_pair(terrain, pose, StereoConfig(), config.sun_azimuth_deg,
                                         config.sun_incidence_deg, seed=seed)
        pts = stereo_cloud(left, right, StereoCalibration.from_dict(calib))[0]
        run = lambda prior: detect_stereo(left, right, calib, prior=prior)  # noqa: E731
    out = {}
    for mode, prior in (("blind", None), ("guided", _truth_prior(terrain, pose, config))):
        t0 = time.process_time()
        dets = run(prior)
        out[mode] = (dets, time.process_time() - t0)
    return out, pts


def evaluate_view(sensor: str, terrain: Terrain, pose: Pose, seed: int, config: KppConfig) -> dict[str, Any]:
    """Detect from ``pose`` (blind and prior-guided) and score against the truth: target found, its errors,
    false alarms, time, and whether its bowl was visible to the sensor. Keys of the guided run carry a ``guided_``
    prefix."""
    cr = terrain.craters
    xy = map_to_rover(pose, cr[["x_m", "y_m"]].to_numpy())
    diam = cr["diameter_m"].to_numpy()
    target = int(np.flatnonzero(cr["crater_id"].to_numpy() == TARGET_ID)[0])
    runs, pts = _detect(sensor, terrain, pose, seed, config)
    n_bowl = bowl_returns(pts, terrain, pose, config)
    row: dict[str, Any] = {"bowl_returns": n_bowl, "visible": n_bowl >= config.visible_min_returns}
    for mode, (dets, dt) in runs.items():
        pre = "" if mode == "blind" else "guided_"
        m = match(dets, xy, diam, config)
        hit = np.flatnonzero(m == target)
        row[pre + "detected"] = bool(len(hit))
        row[pre + "detect_s"] = dt
        row[pre + "false_alarms"] = int(np.sum((m < 0) | (diam[np.maximum(m, 0)] < config.fa_min_diameter_m)))
        if len(hit):
            k = int(hit[0])
            row[pre + "pos_err_m"] = float(np.hypot(dets.x_forward_m[k] - xy[target, 0],
                                                    dets.y_left_m[k] - xy[target, 1]))
            row[pre + "diam_err_m"] = float(abs(dets.diameter_m[k] - diam[target]))
            row[pre + "diam_signed_m"] = float(dets.diameter_m[k] - diam[target])
    return row


def view_pose(diameter_m: float, near_rim_m: float, approach_deg: float, yaw_offset_deg: float = 0.0) -> Pose:
    """Rover pose whose near-rim distance to the crater at the origin is ``near_rim_m``, looking at it."""
    a = np.radians(approach_deg)
    d = near_rim_m + 0.5 * diameter_m
    return Pose(-d * np.cos(a), -d * np.sin(a), float(a + np.radians(yaw_offset_deg)))


def _p997(values: list[float]) -> float | None:
    return float(np.percentile(values, 99.7)) if values else None


def summarise(rows: list[dict[str, Any]], pre: str = "") -> dict[str, Any]:
    """Pd, 3-sigma errors, false alarms per scan and median detection time over a list of views (``pre`` =
    "guided_" for the prior-guided runs)."""
    if not rows:
        return {"n": 0}
    det = [r for r in rows if r[pre + "detected"]]
    pos, dia = [r[pre + "pos_err_m"] for r in det], [r[pre + "diam_err_m"] for r in det]
    seen = [r[pre + "detected"] for r in rows if r["visible"]]
    return {"n": len(rows), "pd": float(np.mean([r[pre + "detected"] for r in rows])),
            "n_visible": len(seen), "pd_visible": float(np.mean(seen)) if seen else None,
            "pos_err_p997_m": _p997(pos), "diam_err_p997_m": _p997(dia),
            "pos_err_median_m": float(np.median(pos)) if pos else None,
            "diam_bias_median_m": float(np.median([r[pre + "diam_signed_m"] for r in det])) if det else None,
            "fa_per_scan": float(np.mean([r[pre + "false_alarms"] for r in rows])),
            "detect_ms_median": 1e3 * float(np.median([r[pre + "detect_s"] for r in rows]))}


def summarise_modes(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """``summarise`` for the blind runs, with the prior-guided summary under ``guided``."""
    return {**summarise(rows), "guided": summarise(rows, "guided_")}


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
        out[sensor] = {"cells": {f"D={d:g},r={r:g}": summarise_modes(v) for (d, r), v in sorted(cells.items())},
                       "all": summarise_modes([x for v in cells.values() for x in v]),
                       "target_5_10m_within_15m": summarise_modes([x for (d, r), v in cells.items()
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
        out[name] = {"diameter_m": diameter, "near_rim_m": rng, "yaw_offset_deg": yaw, **summarise_modes(rows)}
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
                f"{_fmt(c['pd'], '.2f'):>8} {_fmt(c['pos_err_p997_m'], '.2f'):>5} "
                f"{_fmt(c['diam_err_p997_m'], '.2f'):>5}"
                for c in cells))
        for label, key in (("blind", None), ("prior-guided", "guided")):
            t, a = res["target_5_10m_within_15m"], res["all"]
            t, a = (t, a) if key is None else (t[key], a[key])
            lines.append(f"{label:>12}: 5-10 m craters within 15 m: Pd {_fmt(t['pd'], '.2f')} (bowl visible in "
                         f"{t['n_visible']}/{t['n']} views: Pd {_fmt(t['pd_visible'], '.2f')}), 3-sigma centre "
                         f"{_fmt(t['pos_err_p997_m'], '.2f')} m, diameter {_fmt(t['diam_err_p997_m'], '.2f')} m "
                         f"(median bias {_fmt(t['diam_bias_median_m'], '+.2f')} m); "
                         f"all cells: Pd {_fmt(a['pd'], '.2f')}, false alarms per scan {_fmt(a['fa_per_scan'], '.2f')}"
                         f"; detection {_fmt(a['detect_ms_median'], '.0f')} ms CPU median")
    if "stereo_failure_cases" in result:
        lines.append("\nstereo failure cases: Pd / 3-sigma centre error m / false alarms per scan (blind | guided)")
        for name, c in result["stereo_failure_cases"].items():
            g = c["guided"]
            lines.append(f"  {name:<22} D={c['diameter_m']:g} m near rim {c['near_rim_m']:g} m: Pd "
                         f"{_fmt(c['pd'], '.2f')}, centre {_fmt(c['pos_err_p997_m'], '.2f')} m, "
                         f"FA {_fmt(c['fa_per_scan'], '.2f')} | Pd {_fmt(g['pd'], '.2f')}, centre "
                         f"{_fmt(g['pos_err_p997_m'], '.2f')} m, FA {_fmt(g['fa_per_scan'], '.2f')}")
    return "\n".join(lines)


def _floats(text: str) -> tuple[float, ...]:
    """Parse a comma list of numbers (a CLI argument)."""
    try:
        return tuple(float(v) for v in text.split(",") if v)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a comma list of numbers, got {text!r}") from None


def main(argv: list[str] | None = None) -> int:
    """Run the KPP sweep (and the stereo failure cases), print the tables, write the JSON."""
    parser = argparse.ArgumentParser(prog="python -m pipelines.bench.onboard", description=__doc__.splitlines()[0])
    parser.add_argument("--sensors", default="lidar,stereo", help="comma list of lidar,stereo")
    parser.add_argument("--quick", action="store_true", help="one seed and two approach azimuths per sensor")
    parser.add_argument("--tune", action="store_true", help="run the tuning seeds instead of the held-out report seeds")
    parser.add_argument("--diameters", type=_floats, default=None,
                        help="comma list of crater diameters (m) to run, e.g. 5,10 (default: all)")
    parser.add_argument("--ranges", type=_floats, default=None,
                        help="comma list of near-rim ranges (m) to run, e.g. 5,10,15 (default: all)")
    parser.add_argument("--lidar", default=KppConfig.lidar_model, choices=sorted(LIDAR_MODELS),
                        help=f"simulated lidar beam pattern (default {KppConfig.lidar_model}, the HDL-32E)")
    parser.add_argument("--no-failure-cases", action="store_true", help="skip the stereo failure cases")
    parser.add_argument("--out", type=Path, default=OUT_JSON)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    sensors = tuple(s for s in args.sensors.split(",") if s)
    if set(sensors) - {"lidar", "stereo"}:
        print(f"--sensors: expected lidar and/or stereo, got {args.sensors}", file=sys.stderr)
        return 2
    config = KppConfig(lidar_model=args.lidar)
    if args.tune:
        config = dataclasses.replace(config, seeds=config.tuning_seeds)
    if args.quick:
        config = dataclasses.replace(config, approach_deg=(0.0, 180.0),
                                     seeds={k: v[:1] for k, v in config.seeds.items()})
    if args.diameters:
        config = dataclasses.replace(config, diameters_m=args.diameters)
    if args.ranges:
        config = dataclasses.replace(config, near_rim_ranges_m=args.ranges)
    t0 = time.perf_counter()
    result: dict[str, Any] = {"config": dataclasses.asdict(config), "kpp": run_kpp(sensors, config)}
    if "stereo" in sensors and not args.no_failure_cases:
        result["stereo_failure_cases"] = run_stereo_failure_cases(config)
    result["wall_s"] = time.perf_counter() - t0
    print(format_tables(result, config))
    write_text_atomic(args.out, json.dumps(result, indent=2))
    plot_kpp({"": result["kpp"]}, args.out.with_suffix(".png"))
    print(f"\nwrote {args.out} and {args.out.with_suffix('.png').name} in {result['wall_s']:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
