"""``make bench-map``: km^2 of 0.5 m/px orbital map catalogued per minute, and 1 -> 2 worker scaling.

Each run builds a fresh synthetic orbital-only site (terrain, NAC-like image, DTM from ``sim``; seeds
1000+ that no tuning used) and times the map pipeline from orbital detection to the exported catalog
(``orbital_detect`` .. ``catalog``; the Dask workers are started and have imported the detector,
untimed, before). Also times the
onboard tile reader on a 500 m tile of 10^4 craters. Prints a table and writes ``build/bench/map.json``.
"""
from __future__ import annotations

import argparse
import importlib
import json
import logging
import statistics
import tempfile
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import pandas as pd
from distributed import Client

from catalog.atomic import write_text_atomic
from catalog.crs import site_crs
from catalog.db import write_catalog
from onboard.tiles import read_craters
from pipelines.map import build_site_catalog, build_stages, site_build_dir
from pipelines.stage_config import load_map_config
from pipelines.stage_detect import DEFAULT_DETECTOR, LazyCluster, local_cluster
from pipelines.stages import run_stages

log = logging.getLogger("pipelines.bench.map")

OUT_JSON = Path("build/bench/map.json")
LON0, LAT0 = 177.6, -45.46


@dataclass(frozen=True)
class BenchConfig:
    """size_m: side of each synthetic site (1000 m = 1 km^2, 2000 x 2000 px); seeds: one site per seed;
    workers: Dask worker counts to compare (1 thread each); method: detector method ("fused" = CNN +
    classical); sun angles in degrees."""

    size_m: float = 1000.0
    seeds: tuple[int, ...] = (1000, 1001)
    workers: tuple[int, ...] = (1, 2)
    method: str = "fused"
    sun_azimuth_deg: float = 135.0
    sun_incidence_deg: float = 60.0


def make_orbital_site(root: Path, seed: int, config: BenchConfig) -> Path:
    """Write a 0.5 m/px NAC-like image and 2 m DTM of a fresh terrain plus a real-kind site TOML."""
    from sim.io import write_geotiff
    from sim.orbital import orbital_dtm, orbital_image
    from sim.terrain import TerrainConfig, make_terrain

    terrain = make_terrain(TerrainConfig(size_m=config.size_m, res_m=0.5), seed=seed)
    crs = site_crs(LON0, LAT0)
    tags = {"SUN_AZIMUTH_DEG": config.sun_azimuth_deg, "SUN_INCIDENCE_DEG": config.sun_incidence_deg}
    image, transform = orbital_image(terrain, 0.5, config.sun_azimuth_deg, config.sun_incidence_deg, seed=seed)
    write_geotiff(root / "nac.tif", image, transform, crs, tags=tags)
    dtm, transform = orbital_dtm(terrain, 2.0, seed=seed)
    write_geotiff(root / "dtm.tif", dtm, transform, crs, tags=tags)
    toml = root / f"bench{seed}.toml"
    toml.write_text(f'[site]\nname = "bench{seed}"\nkind = "real"\nlon_deg = {LON0}\nlat_deg = {LAT0}\n'
                    f'sun_azimuth_deg = {config.sun_azimuth_deg}\nsun_incidence_deg = {config.sun_incidence_deg}\n'
                    f'orbital_image = "nac.tif"\norbital_dem = "dtm.tif"\n'
                    f'[orbital_detect]\nmethod = "{config.method}"\n')
    return toml


def time_build(toml: Path, build_root: Path, n_workers: int) -> tuple[float, int]:
    """Seconds of a full build after the site stage, on a warm ``n_workers`` local cluster; and craters."""
    config = load_map_config(toml)
    site_stage = build_stages(config, LazyCluster(config.dask))[0]
    run_stages([site_stage], site_build_dir(config.site.name, build_root))  # untimed: inputs only
    with local_cluster(n_workers) as cluster, \
            Client(cluster) as client:
        client.run(importlib.import_module, DEFAULT_DETECTOR.partition(":")[0])  # a running cluster has it loaded
        t0 = time.perf_counter()
        summary = build_site_catalog(toml, build_root, client=client,
                                     force=("orbital_detect", "ortho", "ortho_detect", "merge", "depth", "catalog"))
        return time.perf_counter() - t0, int(summary["n_craters"])


def time_tile_reads(root: Path, n_craters: int = 10_000, repeats: int = 50, seed: int = 1000) -> dict:
    """Median / p95 milliseconds of ``onboard.tiles.read_craters`` on one 500 m tile of ``n_craters``."""
    rng = np.random.default_rng(seed)
    craters = pd.DataFrame({"x_m": rng.uniform(0.0, 500.0, n_craters), "y_m": rng.uniform(0.0, 500.0, n_craters),
                            "diameter_m": rng.uniform(1.0, 50.0, n_craters)})
    write_catalog(craters, root / "tile_bench", site_crs(LON0, LAT0))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        read_craters(root / "tile_bench", (0.0, 0.0, 500.0, 500.0))
        times.append((time.perf_counter() - t0) * 1e3)
    return {"n_craters": n_craters, "median_ms": float(np.median(times)), "p95_ms": float(np.percentile(times, 95)),
            "target_ms": 10.0}


def run(config: BenchConfig) -> dict:
    """Every (seed, workers) run and the per-worker-count medians."""
    area_km2 = (config.size_m / 1000.0) ** 2
    runs = []
    with tempfile.TemporaryDirectory(prefix="bench_map_") as tmp:
        for seed in config.seeds:
            site_dir = Path(tmp) / f"s{seed}"
            site_dir.mkdir()
            toml = make_orbital_site(site_dir, seed, config)
            for n in config.workers:
                seconds, n_craters = time_build(toml, site_dir / "build", n)
                runs.append({"seed": seed, "workers": n, "seconds": seconds, "n_craters": n_craters,
                             "km2_per_min": area_km2 / (seconds / 60.0)})
                log.info("seed %d, %d workers: %.1f s, %d craters", seed, n, seconds, n_craters)
        tile_reads = time_tile_reads(Path(tmp))
    medians = {n: statistics.median(r["km2_per_min"] for r in runs if r["workers"] == n) for n in config.workers}
    base = medians[config.workers[0]]
    return {"config": asdict(config), "area_km2_per_site": area_km2, "runs": runs,
            "median_km2_per_min": {str(n): v for n, v in medians.items()},
            "scaling_vs_first": {str(n): v / base for n, v in medians.items()}, "target_km2_per_min": 5.0,
            "onboard_tile_read": tile_reads}


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, print the table, write build/bench/map.json."""
    parser = argparse.ArgumentParser(prog="python -m pipelines.bench.map", description=__doc__.splitlines()[0])
    parser.add_argument("--size-m", type=float, default=BenchConfig.size_m)
    parser.add_argument("--seeds", type=int, nargs="+", default=list(BenchConfig.seeds))
    parser.add_argument("--workers", type=int, nargs="+", default=list(BenchConfig.workers))
    parser.add_argument("--method", default=BenchConfig.method)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s",
                        datefmt="%H:%M:%S")
    logging.getLogger("distributed").setLevel(logging.WARNING)
    result = run(BenchConfig(size_m=args.size_m, seeds=tuple(args.seeds), workers=tuple(args.workers),
                             method=args.method))
    print(f"\nbench-map: {result['area_km2_per_site']:.2f} km^2 sites at 0.5 m/px, method {args.method}")
    print(f"{'workers':>7} {'median km^2/min':>16} {'scaling':>8} {'target':>7}")
    for n, v in result["median_km2_per_min"].items():
        print(f"{n:>7} {v:>16.2f} {result['scaling_vs_first'][n]:>8.2f} {'>= 5':>7}")
    reads = result["onboard_tile_read"]
    print(f"onboard read_craters, one 500 m tile of {reads['n_craters']} craters: median {reads['median_ms']:.2f} ms,"
          f" p95 {reads['p95_ms']:.2f} ms (target <= 10 ms)")
    OUT_JSON.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(OUT_JSON, json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
