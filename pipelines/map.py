"""``python -m pipelines.map --site NAME``: build a site's crater catalog end to end (``make map``).

Stages (each resumable, written to ``build/NAME/<stage>/``, see ``pipelines.stages``):
site -> orbital_detect -> ortho -> ortho_detect -> merge -> depth -> catalog.
The catalog is ``build/NAME/catalog/`` (``manifest.json`` + GeoParquet tiles, ``catalog.db``).
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import rasterio

from catalog.atomic import atomic_path
from catalog.db import read_catalog, validate_catalog, write_catalog
from catalog.db.evaluate import compare_to_truth
from catalog.detect.matching import MatchConfig
from pipelines.stage_config import MapConfig, load_map_config
from pipelines.stage_depth import fill_depths
from pipelines.stage_detect import (DEFAULT_DETECTOR, DetectJob, LazyCluster, detect_raster, detector_name,
                                    empty_detections, lazy_cluster)
from pipelines.stage_merge import merge_sources
from pipelines.stage_ortho import (COVERAGE_TIF, ORTHO_DEM_TIF, ORTHO_TIF, OrthoBuilder, build_ortho_default,
                                   coverage_sampler, fully_covered, has_ortho, run_ortho)
from pipelines.stage_site import load_site_inputs, real_site_files, run_site
from pipelines.cli import configure_logging, run_job
from pipelines.stages import Stage, StageContext, run_stages

log = logging.getLogger("pipelines.map")

BUILD_ROOT = Path("build")
DETECTIONS = "detections.parquet"
STAGE_NAMES = ("site", "orbital_detect", "ortho", "ortho_detect", "merge", "depth", "catalog")
#: craters smaller than this many orbital pixels are not scored against the truth (below detectability)
EVAL_MIN_DIAMETER_PX = 4.0
#: trained weights the default detector loads (``catalog.detect.cnn.DEFAULT_WEIGHTS`` lives here); hashed
#: as inputs of the detection stages so new weights rerun them
MODELS_DIR = Path(__file__).resolve().parents[1] / "models" / "crater_cnn"


def _write_frame(frame: pd.DataFrame, path: Path) -> None:
    with atomic_path(path) as tmp:
        frame.to_parquet(tmp, index=False)


def build_stages(config: MapConfig, cluster: LazyCluster, detector: str | Callable = DEFAULT_DETECTOR,
                 ortho_builder: OrthoBuilder = build_ortho_default) -> list[Stage]:
    """The stage list of a site build. ``detector`` / ``ortho_builder`` default to ``catalog.detect`` and
    ``catalog.ortho``; tests inject stand-ins."""
    spec = config.site
    name = detector_name(detector)
    detect_code = ("pipelines.stage_detect", name.partition(":")[0])
    weights = tuple(sorted(p for p in MODELS_DIR.glob("*") if p.is_file())) if detector == DEFAULT_DETECTOR else ()

    def site(ctx: StageContext) -> dict[str, Any]:
        return run_site(spec, ctx)

    def orbital_detect(ctx: StageContext) -> dict[str, Any]:
        inputs = load_site_inputs(ctx.upstream("site"))
        job = DetectJob(str(inputs.orbital_image), str(inputs.orbital_dem), inputs.sun_azimuth_deg,
                        inputs.sun_incidence_deg, config.orbital_detect, inputs.orbital_image.stem,
                        str(ctx.out_dir / "parts"), detector)
        found = detect_raster(job, cluster.client)
        _write_frame(found, ctx.out_dir / DETECTIONS)
        return {"n_detections": len(found)}

    def ortho(ctx: StageContext) -> dict[str, Any]:
        return run_ortho(load_site_inputs(ctx.upstream("site")), config.ortho, ctx, ortho_builder)

    def ortho_detect(ctx: StageContext) -> dict[str, Any]:
        ortho_dir = ctx.upstream("ortho")
        inputs = load_site_inputs(ctx.upstream("site"))
        if not has_ortho(ortho_dir):
            found = empty_detections()
        else:
            job = DetectJob(str(ortho_dir / ORTHO_TIF), str(ortho_dir / ORTHO_DEM_TIF), inputs.sun_azimuth_deg,
                            inputs.sun_incidence_deg, config.ortho_detect, "descent_ortho",
                            str(ctx.out_dir / "parts"), detector)
            found = detect_raster(job, cluster.client)
            found = found[fully_covered(coverage_sampler(ortho_dir), found.x_m, found.y_m, found.diameter_m)]
        _write_frame(found.reset_index(drop=True), ctx.out_dir / DETECTIONS)
        return {"n_detections": len(found)}

    def merge(ctx: StageContext) -> dict[str, Any]:
        orbital = pd.read_parquet(ctx.upstream("orbital_detect") / DETECTIONS)
        highres = pd.read_parquet(ctx.upstream("ortho_detect") / DETECTIONS)
        merged = merge_sources(orbital, highres, coverage_sampler(ctx.upstream("ortho")), config.merge)
        _write_frame(merged, ctx.out_dir / "craters.parquet")
        return {"n_orbital": len(orbital), "n_highres": len(highres), "n_merged": len(merged)}

    def depth(ctx: StageContext) -> dict[str, Any]:
        inputs = load_site_inputs(ctx.upstream("site"))
        merged = pd.read_parquet(ctx.upstream("merge") / "craters.parquet")
        dems = [(inputs.orbital_dem, config.depth.orbital_vertical_sigma_m)]
        if has_ortho(ctx.upstream("ortho")):
            dems.insert(0, (ctx.upstream("ortho") / ORTHO_DEM_TIF, config.depth.ortho_vertical_sigma_m))
        craters = fill_depths(merged, dems, config.depth)
        _write_frame(craters, ctx.out_dir / "craters.parquet")
        return {"n_craters": len(craters), "n_with_depth": int(np.isfinite(craters.depth_m).sum())}

    def catalog(ctx: StageContext) -> dict[str, Any]:
        inputs = load_site_inputs(ctx.upstream("site"))
        craters = pd.read_parquet(ctx.upstream("depth") / "craters.parquet")
        manifest = write_catalog(craters, ctx.out_dir, inputs.crs, extent_m=inputs.extent_m, config=config.catalog)
        report = validate_catalog(ctx.out_dir)
        return {"n_craters": report["n_craters"], "n_tiles": report["n_tiles"],
                "content_sha256": manifest["content_sha256"]}

    asdict = dataclasses.asdict
    return [
        Stage("site", site, inputs=real_site_files(spec), params={"site": asdict(spec)},
              code=("pipelines.stage_site", "catalog.crs") + (("sim",) if spec.kind == "synthetic" else ())),
        Stage("orbital_detect", orbital_detect, deps=("site",), inputs=weights,
              params={"detect": asdict(config.orbital_detect), "detector": name}, code=detect_code),
        Stage("ortho", ortho, deps=("site",), params={"ortho": config.ortho, "builder": ortho_builder.__qualname__},
              code=tuple(dict.fromkeys(("pipelines.stage_ortho", ortho_builder.__module__)))
              + (("catalog.ortho",) if ortho_builder is build_ortho_default else ())),
        Stage("ortho_detect", ortho_detect, deps=("site", "ortho"), inputs=weights,
              params={"detect": asdict(config.ortho_detect), "detector": name, "coverage": COVERAGE_TIF},
              code=detect_code),
        Stage("merge", merge, deps=("orbital_detect", "ortho", "ortho_detect"), params={"merge": asdict(config.merge)},
              code=("pipelines.stage_merge", "catalog.db.position_sigma", "pipelines.stage_ortho")),
        Stage("depth", depth, deps=("site", "ortho", "merge"), params={"depth": asdict(config.depth)},
              code=("pipelines.stage_depth", "catalog.detect")),   # the DTM measurement is catalog.detect.measure
        Stage("catalog", catalog, deps=("site", "depth"), params={"catalog": asdict(config.catalog)},
              code=("catalog.db", "catalog.crs", "onboard.tile_schema", "onboard.tiles")),
    ]


def truth_scores(build_dir: Path) -> dict[str, float]:
    """Precision, recall and F1 of the built catalog against the site's truth (empty without truth)."""
    inputs = load_site_inputs(build_dir / "site")
    if inputs.truth_craters is None:
        return {}
    with rasterio.open(inputs.orbital_image) as src:
        min_d = EVAL_MIN_DIAMETER_PX * float(src.res[0])
        floor = MatchConfig(floor_px=1.5 * float(src.res[0]))
    scores = compare_to_truth(read_catalog(build_dir / "catalog"), pd.read_parquet(inputs.truth_craters), min_d,
                              np.array([min_d, np.inf]), floor).scores
    return {k: scores[k] for k in ("precision", "recall", "f1", "min_diameter_m")}


def site_build_dir(site_name: str, build_root: str | Path = BUILD_ROOT) -> Path:
    """``build_root/NAME``: where a site's stage folders live."""
    return Path(build_root) / site_name


def build_site_catalog(site_name: str | Path, build_root: str | Path = BUILD_ROOT, force: tuple[str, ...] = (),
                       scheduler: str | None = None, detector: str | Callable = DEFAULT_DETECTOR,
                       ortho_builder: OrthoBuilder = build_ortho_default, client=None) -> dict[str, Any]:
    """Build (or bring up to date) the catalog of a site; returns a summary dict.

    ``site_name``: a name under ``pipelines/sites/`` or a TOML path. ``force``: stage names to rerun.
    ``scheduler``: Dask scheduler address (overrides the config and ``DASK_SCHEDULER_ADDRESS``);
    ``client``: an existing dask.distributed client to use instead. Summary keys: ``site``,
    ``catalog_dir``, ``n_craters``, ``n_tiles``, ``stages`` ({name: "ran"|"skipped"}), ``seconds`` and,
    for a site with truth, ``precision``, ``recall``, ``f1`` (craters >= ``min_diameter_m``).
    Raises :class:`pipelines.stages.StageError` naming the failed stage.
    """
    config = load_map_config(site_name)
    if scheduler:
        config = dataclasses.replace(config, dask=dataclasses.replace(config.dask, scheduler=scheduler))
    build_dir = site_build_dir(config.site.name, build_root)
    t0 = time.perf_counter()
    with lazy_cluster(config.dask, client) as cluster:
        results = run_stages(build_stages(config, cluster, detector, ortho_builder), build_dir, force=force)
    catalog = next(r for r in results if r.name == "catalog")
    return {"site": config.site.name, "catalog_dir": str(build_dir / "catalog"),
            "n_craters": catalog.summary.get("n_craters"), "n_tiles": catalog.summary.get("n_tiles"),
            "stages": {r.name: r.status for r in results}, "seconds": round(time.perf_counter() - t0, 1),
            **truth_scores(build_dir)}


def main(argv: list[str] | None = None) -> int:
    """CLI entry point; bad input and failed stages print one line and exit 2 / 1."""
    parser = argparse.ArgumentParser(prog="python -m pipelines.map", description=__doc__.splitlines()[0])
    parser.add_argument("--site", default="demo", help="site name under pipelines/sites/ or a .toml path")
    parser.add_argument("--build-root", default=str(BUILD_ROOT), help="build folder (default: build)")
    parser.add_argument("--force", nargs="*", default=(), choices=STAGE_NAMES, help="stages to rerun")
    parser.add_argument("--scheduler", help="address of an existing Dask scheduler")
    args = parser.parse_args(argv)
    configure_logging()
    import distributed  # noqa: F401  (sets its loggers up on import; quieten them afterwards)

    logging.getLogger("distributed").setLevel(logging.WARNING)

    def job() -> None:
        summary = build_site_catalog(args.site, args.build_root, tuple(args.force), args.scheduler)
        print(f"{summary['site']}: {summary['n_craters']} craters in {summary['n_tiles']} tiles -> "
              f"{summary['catalog_dir']} ({summary['seconds']} s; "
              + ", ".join(f"{k} {v}" for k, v in summary["stages"].items()) + ")")

    return run_job(job)


if __name__ == "__main__":
    sys.exit(main())
