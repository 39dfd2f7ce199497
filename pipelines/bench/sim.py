"""Simulator benchmark (issue 3): generation speeds and truth-consistency on held-out seeds.

    python -m pipelines.bench.sim [--quick] [--out build/bench/sim.json] [--seed0 1000]

Speed targets on the 2-core machine: 1 km DEM at 0.2 m/px <= 60 s, one 1024 x 1024 descent frame <= 2 s,
one lidar scan <= 0.5 s, one stereo pair <= 3 s. Quality: crater density N(>5 m) vs the SFD (> 10^3 per km^2),
measured rim-to-floor depth and crest diameter of young craters vs the truth table. Seeds start at --seed0;
nothing was tuned on them (tuning used seeds 0-20).
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import time
from pathlib import Path

import numpy as np

from catalog.atomic import write_text_atomic
from onboard import Pose
from sim.descent import DescentConfig, DescentRenderer, descent_trajectory
from sim.render import render_ortho
from sim.rover import LidarConfig, StereoConfig, lidar_scan, stereo_pair
from sim.sfd import cumulative_density
from sim.terrain import TerrainConfig, make_terrain

log = logging.getLogger("bench.sim")

TARGETS_S = {"dem_1km_0.2m": 60.0, "descent_frame_1024": 2.0, "lidar_scan": 0.5, "stereo_pair": 3.0}


def _timed(fn, repeats: int) -> tuple[float, object, float]:
    """Median wall time (s), the last result, and the median CPU time (s) of this process over ``repeats`` calls.

    The machine is shared: CPU time is what the call costs on an idle core, wall time what it took here.
    """
    walls, cpus, out = [], [], None
    for _ in range(repeats):
        w0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        walls.append(time.perf_counter() - w0)
        cpus.append(time.process_time() - c0)
    return float(np.median(walls)), out, float(np.median(cpus))


def _crater_truth(terrain) -> dict:
    """Median measured/true depth and diameter of young, large craters (profiles through the centre)."""
    c = terrain.craters
    half = 0.5 * terrain.config.size_m - 30.0
    young = c[(c.age < 0.25) & (c.diameter_m > 8.0) & (c.x_m.abs() < half) & (c.y_m.abs() < half)]
    ratios = []
    for row in young.itertuples():
        offsets = np.arange(-1.5 * row.diameter_m, 1.5 * row.diameter_m, terrain.res_m / 2)
        z = terrain.height_at(row.x_m + offsets, np.full_like(offsets, row.y_m))
        inner = np.abs(offsets) <= 0.75 * row.diameter_m
        left = np.argmax(np.where((offsets < 0) & inner, z, -np.inf))
        right = np.argmax(np.where((offsets > 0) & inner, z, -np.inf))
        floor = z[np.abs(offsets) < 0.2 * row.diameter_m].min()
        ratios.append(((0.5 * (z[left] + z[right]) - floor) / row.depth_m,
                       (offsets[right] - offsets[left]) / row.diameter_m))
    r = np.array(ratios)
    return {"n_craters_checked": int(len(r)), "depth_ratio_median": float(np.median(r[:, 0])),
            "depth_ratio_p90_abs_err": float(np.percentile(np.abs(r[:, 0] - 1), 90)),
            "diameter_ratio_median": float(np.median(r[:, 1])),
            "diameter_ratio_p90_abs_err": float(np.percentile(np.abs(r[:, 1] - 1), 90))}


def run(quick: bool, seed0: int) -> dict:
    """All measurements; ``quick`` uses a 300 m site (timings then do not test the 1 km target)."""
    size = 300.0 if quick else 1000.0
    results: dict = {"quick": quick, "seed0": seed0, "targets_s": TARGETS_S}
    results["load_average_1min_start"] = os.getloadavg()[0]
    results["dem_200m_0.5m_s"], _, results["dem_200m_0.5m_cpu_s"] = _timed(
        lambda: make_terrain(TerrainConfig(size_m=200.0, res_m=0.5), seed=seed0), 3)
    results["dem_s"], terrain, results["dem_cpu_s"] = _timed(
        lambda: make_terrain(TerrainConfig(size_m=size, res_m=0.2), seed=seed0), 1)
    results["dem_size_m"] = size
    n5 = cumulative_density(terrain.craters.diameter_m.to_numpy(), (size / 1000.0) ** 2, np.array([5.0]))[0]
    results["craters_per_km2_gt5m"] = float(n5)
    results["craters_per_km2_gt5m_model"] = float(terrain.config.sfd.cumulative(5.0))
    results.update(_crater_truth(terrain))
    crop = terrain.height[:2000, :2000]
    results["render_ortho_2000px_s"], _, results["render_ortho_2000px_cpu_s"] = _timed(
        lambda: render_ortho(crop, 0.2, 135.0, 60.0), 2)

    config = DescentConfig(n_frames=5)
    frames = descent_trajectory(terrain, config, seed=seed0)
    renderer = DescentRenderer(terrain, 135.0, 60.0, config)
    for f in frames:                                  # build the pyramid levels outside the timing
        renderer.render(f, seed=0)
    per_frame = [_timed(lambda f=f: renderer.render(f, seed=1), 1) for f in frames]
    results["descent_frame_s"] = float(np.median([t for t, _, _ in per_frame]))
    results["descent_frame_max_s"] = float(np.max([t for t, _, _ in per_frame]))
    results["descent_frame_cpu_s"] = float(np.median([c for _, _, c in per_frame]))

    rng = np.random.default_rng(seed0)
    poses = [Pose(*rng.uniform(-0.3 * size, 0.3 * size, 2), rng.uniform(-np.pi, np.pi)) for _ in range(5)]
    lidar = [_timed(lambda p=p: lidar_scan(terrain, p, LidarConfig(), seed=1), 1) for p in poses]
    results["lidar_scan_s"] = float(np.median([t for t, _, _ in lidar]))
    results["lidar_scan_cpu_s"] = float(np.median([c for _, _, c in lidar]))
    results["lidar_points_median"] = int(np.median([len(pts) for _, pts, _ in lidar]))
    stereo_pair(terrain, poses[0], StereoConfig(), 135.0, 60.0, seed=0)          # warm the detail cache
    stereo = [_timed(lambda p=p: stereo_pair(terrain, p, StereoConfig(), 135.0, 60.0, seed=1), 1) for p in poses[:3]]
    results["stereo_pair_s"] = float(np.median([t for t, _, _ in stereo]))
    results["stereo_pair_cpu_s"] = float(np.median([c for _, _, c in stereo]))
    results["load_average_1min_end"] = os.getloadavg()[0]
    return results


def table(r: dict) -> str:
    """Markdown table of the measurements against the targets (wall time on the shared machine, CPU time)."""
    def status(key: str, target: float) -> str:
        if r[f"{key}_s"] <= target:
            return "met"
        return "met in CPU time, not in wall time" if r[f"{key}_cpu_s"] <= target else "NOT met"

    def timing(key: str) -> str:
        return f"{r[f'{key}_s']:.2f} s ({r[f'{key}_cpu_s']:.2f} s)"
    dem = "1 km DEM at 0.2 m/px" if not r["quick"] else f"{r['dem_size_m']:.0f} m DEM at 0.2 m/px (quick)"
    lines = [
        "| quantity | wall (CPU) | target | status |", "|---|---|---|---|",
        f"| {dem} | {timing('dem')} | <= 60 s | {status('dem', 60.0) if not r['quick'] else 'n/a'} |",
        f"| 200 m DEM at 0.5 m/px (CNN tiles) | {timing('dem_200m_0.5m')} | well under 1 s | "
        f"{status('dem_200m_0.5m', 1.0)} |",
        f"| render_ortho 2000 x 2000 (Hapke + shadows) | {timing('render_ortho_2000px')} | a few s | "
        f"{status('render_ortho_2000px', 5.0)} |",
        f"| descent frame 1024 x 1024 (median; max wall {r['descent_frame_max_s']:.2f} s) | "
        f"{timing('descent_frame')} | <= 2 s | {status('descent_frame', 2.0)} |",
        f"| lidar scan ({r['lidar_points_median']} points) | {timing('lidar_scan')} | <= 0.5 s | "
        f"{status('lidar_scan', 0.5)} |",
        f"| stereo pair 2 x 1176 x 864 | {timing('stereo_pair')} | <= 3 s | {status('stereo_pair', 3.0)} |",
        f"| craters D > 5 m per km^2 | {r['craters_per_km2_gt5m']:.0f} (SFD {r['craters_per_km2_gt5m_model']:.0f})"
        f" | > 1000 | {'met' if r['craters_per_km2_gt5m'] > 1000 else 'NOT met'} |",
        f"| young craters: DEM depth / truth, median (p90 abs error) | {r['depth_ratio_median']:.3f} "
        f"({r['depth_ratio_p90_abs_err']:.3f}), n = {r['n_craters_checked']} | ~1 | - |",
        f"| young craters: DEM crest diameter / truth | {r['diameter_ratio_median']:.3f} "
        f"({r['diameter_ratio_p90_abs_err']:.3f}) | ~1 | - |",
        f"\nload average (1 min) at start / end: {r['load_average_1min_start']:.1f} / "
        f"{r['load_average_1min_end']:.1f} on 2 cores",
    ]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, print the table, write JSON."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="300 m site instead of 1 km (smoke test)")
    parser.add_argument("--out", default="build/bench/sim.json")
    parser.add_argument("--seed0", type=int, default=1000)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    results = run(args.quick, args.seed0)
    print(table(results))
    write_text_atomic(Path(args.out), json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
