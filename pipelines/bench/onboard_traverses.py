"""``python -m pipelines.bench.onboard_traverses``: the seed paper's closed-loop traverses on a built site.

Each drive is simulated over the site ``build/NAME/site`` and replayed through the onboard ``Localizer`` for every
sensor and localizer against the catalog the ground pipeline built from the orbital image (``build/NAME/catalog``;
never the simulator's truth), with ``pipelines.traverse.run_traverse``:

- ``rumker``: 50 x 1 m along a straight course past 4-5 catalog craters of 5-20 m (as the paper's Rumker set);
- ``apollo``: 20 x 1 m past 2 craters (the paper's Apollo-like set);
- ``rsim``: 10 m steps along the diagonal of a 320 m map, +-5 deg heading per step, crossing a catalog tile corner;
- ``multi_tile``: a 2 km loop (200 x 10 m, +-5 deg per step about the course to the next corner) around a
  500 m square on the 800 m site ``loop2k`` (``pipelines/sites/loop2k.toml``, ``make map SITE=loop2k``), whose
  catalog has 16 tiles of 200 m: the rover crosses 12 of them and the localizer swaps tiles as it goes; lidar
  only by default (the stereo replay would double its time).

The first three run on the demo site; routes were chosen from the built catalog (craters the rover knows), drive
seeds 3100+ were never used in tuning (tuning used seeds 11-13). Writes ``build/bench/onboard_traverses.json``
and, per drive, the traverse outputs (``summary.json``, PNGs) under ``build/SITE/traverse_bench/<drive>/``.
A drive whose site has not been built is skipped with a warning (``make map SITE=loop2k`` for ``multi_tile``).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import logging
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from catalog.atomic import write_text_atomic
from pipelines.traverse import (BUILD_ROOT, LOCALIZERS, POINTING, SENSORS, TraverseRunConfig, check_built,
                                format_traverse_table, parse_angles, run_traverse)
from sim.rover import LIDAR_MODELS

log = logging.getLogger("pipelines.bench.onboard_traverses")

OUT_JSON = Path("build/bench/onboard_traverses.json")

# Site of each drive (built with `make map SITE=...`).
DRIVE_SITES: dict[str, str] = {"rumker": "demo", "apollo": "demo", "rsim": "demo", "multi_tile": "loop2k"}
_LOOP_M = 250.0    # half side of the multi-tile loop (m)
#: stereo panorama of the drives with 10 m steps (deg)
LONG_STEP_PANS_DEG = (-60.0, 0.0, 60.0)
# Routes (x_m, y_m, heading_deg, map frame): the demo ones picked from its built catalog, the loop geometric.
DRIVES: dict[str, TraverseRunConfig] = {
    "rumker": TraverseRunConfig(steps=50, step_m=1.0, turn_sigma_deg=1.0, course_deg=0.0,
                                start=(-50.0, -120.0, 0.0), seed=3101),
    "apollo": TraverseRunConfig(steps=20, step_m=1.0, turn_sigma_deg=1.0, course_deg=0.0,
                                start=(100.0, 120.0, 0.0), seed=3102),
    # 10 m steps: the panorama's pans spread to -60 / 0 / 60 deg, so the side views keep craters in sight that the
    # forward view passes within a step (docs/benchmarks/onboard.md, round 15); the 1 m-step drives keep -30 / 0 / 30
    "rsim": TraverseRunConfig(steps=32, step_m=10.0, turn_sigma_deg=5.0, course_deg=45.0,
                              start=(-113.0, -113.0, 45.0), seed=3103, stereo_pan_deg=LONG_STEP_PANS_DEG),
    "multi_tile": TraverseRunConfig(steps=200, step_m=10.0, turn_sigma_deg=5.0, start=(-_LOOP_M, -_LOOP_M, 0.0),
                                    waypoints=((_LOOP_M, -_LOOP_M), (_LOOP_M, _LOOP_M), (-_LOOP_M, _LOOP_M),
                                               (-_LOOP_M, -_LOOP_M)),
                                    seed=3104, sensors=("lidar",)),
}


REPEAT_SEED_STEP = 100   # repeat k of a drive uses the drive's seed + k * REPEAT_SEED_STEP (all held out)


def run_drives(site: str | None, names: list[str], build_root: Path,
               sensors: tuple[str, ...] | None = None, repeats: int = 1, seed_offset: int = 0,
               stereo_pointing: str | None = None, stereo_pan_deg: tuple[float, ...] | None = None,
               lidar_model: str | None = None) -> dict[str, Any]:
    """Run the named drives of ``DRIVES`` on ``site`` (default: each drive's own, ``DRIVE_SITES``) with
    ``sensors`` (default each drive's own); returns {drive: traverse summary + wall seconds}.

    ``seed_offset`` is added to every drive seed: 0 = the report seeds (31xx-33xx with 3 repeats); another offset
    gives a disjoint seed set (tuning, or a fresh held-out set), keyed as without it; its traverse outputs go
    to ``traverse_bench_s<offset>/`` instead of ``traverse_bench/``.

    ``repeats`` > 1 drives each route again with other seeds (odometry noise, sensor noise, initial-pose draw and
    the random part of the route): the extra runs are keyed ``<drive>_r<k>``, and ``<drive>_pooled`` holds, per
    sensor and localizer, the median and the worst over the repeats of each metric (``pooled_metrics``).

    ``stereo_pointing`` / ``stereo_pan_deg`` / ``lidar_model`` override the drives' ``TraverseRunConfig`` fields of
    those names; runs with another lidar than the default go to ``traverse_bench_<model>[_s<offset>]/``.

    With ``site`` None, a drive whose own site is not built is skipped (a warning, and {"skipped": reason} in the
    result) as long as another drive can run; otherwise the missing site raises FileNotFoundError.
    """
    out: dict[str, Any] = {}
    missing: dict[str, str] = {}
    for name in names:
        try:
            check_built(site or DRIVE_SITES[name], build_root)
        except FileNotFoundError as exc:
            missing[name] = str(exc)
    if missing and (site is not None or len(missing) == len(names)):
        raise FileNotFoundError(next(iter(missing.values())))
    for name in names:
        if name in missing:
            log.warning("skipping drive %s: %s", name, missing[name])
            out[name] = {"skipped": missing[name]}
            continue
        base = DRIVES[name] if sensors is None else dataclasses.replace(DRIVES[name], sensors=sensors)
        overrides = {k: v for k, v in (("stereo_pointing", stereo_pointing), ("stereo_pan_deg", stereo_pan_deg),
                                       ("lidar_model", lidar_model)) if v is not None}
        base = dataclasses.replace(base, **overrides)
        drive_site = site or DRIVE_SITES[name]
        lidar_tag = "" if base.lidar_model == TraverseRunConfig.lidar_model else f"_{base.lidar_model}"
        seed_tag = f"_s{seed_offset}" if seed_offset else ""
        bench_dir = build_root / drive_site / f"traverse_bench{lidar_tag}{seed_tag}"
        runs = []
        for k in range(repeats):
            key = name if k == 0 else f"{name}_r{k}"
            config = dataclasses.replace(base, seed=base.seed + seed_offset + k * REPEAT_SEED_STEP)
            t0 = time.perf_counter()
            summary = run_traverse(drive_site, config, build_root, out_dir=bench_dir / key)
            out[key] = {**summary, "wall_s": time.perf_counter() - t0}
            runs.append(summary)
            print(f"\n{key} (seed {config.seed}): {config.steps} x {config.step_m:g} m\n"
                  f"{format_traverse_table(summary)}", flush=True)
        if repeats > 1:
            out[f"{name}_pooled"] = pooled_metrics(runs)
    return out


POOLED_KEYS = ("position_err_median_m", "position_err_p997_m", "position_err_p997_converged_m", "heading_err_p997_deg",
               "dead_reckoning_final_m")


def pooled_metrics(runs: list[dict[str, Any]]) -> dict[str, Any]:
    """Per sensor and localizer over repeated drives: {metric: {"median": m, "max": m, "values": [...]}} for the
    ``POOLED_KEYS`` (metres / degrees as in the traverse summary)."""
    out: dict[str, Any] = {"n_runs": len(runs)}
    for sensor in SENSORS:
        for loc in LOCALIZERS:
            rows = [r[sensor][loc] for r in runs if isinstance(r.get(sensor), dict) and loc in r[sensor]]
            if not rows:
                continue
            out.setdefault(sensor, {})[loc] = {
                k: {"median": float(np.median(v)), "max": float(np.max(v)), "values": v}
                for k in POOLED_KEYS if (v := [float(r[k]) for r in rows if r.get(k) is not None])}
    return out


def main(argv: list[str] | None = None) -> int:
    """CLI entry: run the drives, print one table per drive, write the JSON."""
    parser = argparse.ArgumentParser(prog="python -m pipelines.bench.onboard_traverses",
                                     description=__doc__.splitlines()[0])
    parser.add_argument("--site", default=None, help="built site under --build-root (default: each drive's own)")
    parser.add_argument("--drives", default=",".join(DRIVES), help=f"comma list of {','.join(DRIVES)}")
    parser.add_argument("--sensors", default=None, help="comma list of lidar,stereo (default: each drive's own)")
    parser.add_argument("--repeats", type=int, default=1,
                        help="drive each route this many times with other held-out seeds (default: %(default)s)")
    parser.add_argument("--seed-offset", type=int, default=0,
                        help="added to every drive seed (default: %(default)s = the report seeds); e.g. 10000 for "
                             "tuning seeds that no report uses")
    parser.add_argument("--stereo-pointing", choices=POINTING, default=None,
                        help="override the drives' stereo mast pointing (fixed / catalog / panorama)")
    parser.add_argument("--stereo-pan-deg", default=None,
                        help="override the drives' stereo pans, comma list in deg (the fixed cycle or the panorama)")
    parser.add_argument("--lidar", choices=sorted(LIDAR_MODELS), default=None,
                        help=f"override the simulated lidar's beam pattern (default: {TraverseRunConfig.lidar_model})")
    parser.add_argument("--build-root", type=Path, default=BUILD_ROOT)
    parser.add_argument("--out", type=Path, default=OUT_JSON)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    names = [d for d in args.drives.split(",") if d]
    if not names or set(names) - set(DRIVES):
        print(f"--drives: expected a comma list of {','.join(DRIVES)}, got {args.drives!r}", file=sys.stderr)
        return 2
    try:
        sensors = None if args.sensors is None else tuple(s for s in args.sensors.split(",") if s)
        if args.repeats < 1:
            raise ValueError(f"--repeats: need >= 1, got {args.repeats}")
        pans = None if args.stereo_pan_deg is None else parse_angles("--stereo-pan-deg", args.stereo_pan_deg)
        result = run_drives(args.site, names, args.build_root, sensors, args.repeats, args.seed_offset,
                            args.stereo_pointing, pans, args.lidar)
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    write_text_atomic(args.out, json.dumps(result, indent=2))
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
