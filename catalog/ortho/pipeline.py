"""``build_ortho``: descent frames + orbital map -> georegistered cameras, refined DEM, ortho-mosaic, report.

Intermediate products live in ``out_dir/work`` (COLMAP database, sparse model, orbital features) and
are reused by a re-run with the same frames and settings.
"""
from __future__ import annotations

import contextlib
import json
import logging
import shutil
import time
from dataclasses import asdict
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pycolmap

from catalog.atomic import atomic_path, write_text_atomic
from catalog.ortho.cameras import list_frames, read_intrinsics, write_cameras_json
from catalog.ortho.config import OrthoConfig
from catalog.ortho.features import FEATURES_VERSION, extract_and_match, read_features
from catalog.ortho.control import ORBITAL_FEATURES_VERSION, OrbitalFeatures, orbital_features
from catalog.ortho.orthorectify import ground_footprint, orthorectify
from catalog.ortho.rasters import GeoRaster, read_site_rasters, write_cog
from catalog.ortho.georegister import georegister
from catalog.ortho.report import trajectory_png, write_report
from catalog.ortho.sfm import load_model, reconstruct
from catalog.ortho.surface import Grid, refine_dem

log = logging.getLogger(__name__)


@contextlib.contextmanager
def _colmap_log_level() -> Iterator[None]:
    """Keep COLMAP's per-image INFO lines out of the log unless debug logging is on."""
    previous = pycolmap.logging.minloglevel
    pycolmap.logging.minloglevel = 0 if log.isEnabledFor(logging.DEBUG) else 1
    try:
        yield
    finally:
        pycolmap.logging.minloglevel = previous


def _stage_key(frames: list[Path], config: OrthoConfig) -> str:
    stamp = [(p.name, p.stat().st_size, int(p.stat().st_mtime)) for p in frames]
    return json.dumps({"version": FEATURES_VERSION, "frames": stamp, "features": asdict(config.features),
                       "sfm": asdict(config.sfm), "seed": config.seed})


def _sparse_model(frames: list[Path], intr, work: Path, config: OrthoConfig):
    """Features, matches and the SfM model, reused from ``work`` when the inputs are unchanged."""
    key_file, database, model_dir = work / "sfm_key.json", work / "database.db", work / "sparse"
    key = _stage_key(frames, config)
    if key_file.is_file() and key_file.read_text() == key and database.is_file():
        model = load_model(model_dir)
        if model is not None:
            log.info("resuming: reusing %s and %s", database, model_dir)
            return model, database
    # the key file, written last, marks the database and model complete (SQLite cannot be renamed safely)
    for stale in (key_file, database, database.with_name(database.name + "-wal"),
                  database.with_name(database.name + "-shm")):
        stale.unlink(missing_ok=True)
    shutil.rmtree(model_dir, ignore_errors=True)
    with _colmap_log_level():
        extract_and_match(frames, intr, database, config.features, config.num_threads)
        model = reconstruct(database, frames[0].parent, model_dir, config.sfm, config.seed, config.num_threads)
    write_text_atomic(key_file, key)
    return model, database


def _orbital_features(orbital: GeoRaster, dtm: GeoRaster, orbital_tif: Path, work: Path,
                      config: OrthoConfig) -> OrbitalFeatures:
    cache = work / "orbital_features.npz"
    tif = Path(orbital_tif)
    stamp = f"v{ORBITAL_FEATURES_VERSION}:{tif.resolve()}:{tif.stat().st_mtime}:{asdict(config.georegister)}"
    if cache.is_file():
        data = np.load(cache)
        if str(data["stamp"]) == stamp:
            return OrbitalFeatures(data["xyz"], data["descriptors"])
    orb = orbital_features(orbital, dtm, config.georegister, config.num_threads)
    with atomic_path(cache) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(fh, xyz=orb.xyz, descriptors=orb.descriptors, stamp=np.array(stamp))
    return orb


def build_ortho(frames_dir: str | Path, orbital_tif: str | Path, dtm_tif: str | Path, out_dir: str | Path,
                config: OrthoConfig = OrthoConfig()) -> dict:
    """Register the descent frames to the orbital map and write the ortho products to ``out_dir``.

    Writes ``ortho.tif`` (float32 radiance, NaN = not covered), ``dem.tif`` (m above the datum),
    ``coverage.tif`` (uint8, 1 = covered) as COGs in the orbital image's CRS, ``cameras.json`` (map-frame
    poses), ``report.json``/``report.md`` and ``trajectory.png``.  Returns the report dict.
    Raises ValueError / FileNotFoundError naming the input or the frames at fault.
    """
    t0, cpu0 = time.perf_counter(), time.process_time()
    frames_dir, out_dir = Path(frames_dir), Path(out_dir)
    frames = list_frames(frames_dir)
    names = [p.name for p in frames]
    intr = read_intrinsics(frames_dir)
    orbital, dtm = read_site_rasters(Path(orbital_tif), Path(dtm_tif))
    work = out_dir / "work"
    work.mkdir(parents=True, exist_ok=True)

    model, database = _sparse_model(frames, intr, work, config)
    orb = _orbital_features(orbital, dtm, Path(orbital_tif), work, config)
    reg = georegister(model, read_features(database), orb, intr, config.georegister, config.seed,
                      config.num_threads)
    unregistered = [n for n in names if n not in reg.poses]
    if unregistered:
        log.warning("partial reconstruction: %d of %d frames not registered: %s", len(unregistered), len(names),
                    ", ".join(unregistered))
    write_cameras_json(out_dir / "cameras.json", names, reg.poses, intr)

    z_ground = float(np.nanmedian(dtm.data))
    polys = np.vstack([ground_footprint(p, intr, z_ground) for p in reg.poses.values()])
    ob = orbital.bounds()
    bounds = (max(polys[:, 0].min(), ob[0]), max(polys[:, 1].min(), ob[1]),
              min(polys[:, 0].max(), ob[2]), min(polys[:, 1].max(), ob[3]))
    dem_grid = Grid.covering(bounds, config.surface.res_m)
    good = reg.point_rms_px < config.surface.max_point_rms_px
    dem, support = refine_dem(dtm, reg.points[good], dem_grid, config.surface)
    write_cog(out_dir / "dem.tif", dem, dem_grid.transform, orbital.crs, np.nan, "height above datum (m)")

    grid = Grid.covering(bounds, config.mosaic.res_m)
    ortho, best_gsd = orthorectify({p.name: p for p in frames}, reg.poses, intr, dem, dem_grid, grid,
                                   config.mosaic)
    covered = np.isfinite(ortho)
    write_cog(out_dir / "ortho.tif", ortho, grid.transform, orbital.crs, np.nan, "radiance (0-1)")
    write_cog(out_dir / "coverage.tif", covered.astype(np.uint8), grid.transform, orbital.crs, None,
              "1 = covered by a descent frame")
    trajectory_png(out_dir / "trajectory.png", names, reg.poses, intr, orbital, z_ground)

    n_ctl = sum(reg.n_control.values())
    ctl_m = np.sqrt(sum(reg.n_control[n] * reg.control_rms_m[n] ** 2 for n in reg.control_rms_m) / max(n_ctl, 1))
    ctl_px = np.sqrt(sum(reg.n_control[n] * reg.control_rms_px[n] ** 2 for n in reg.control_rms_px) / max(n_ctl, 1))
    frame_rows = []
    for n in names:
        row = {"name": n, "registered": n in reg.poses, "n_control": reg.n_control.get(n, 0),
               "control_rms_m": reg.control_rms_m.get(n), "posed_on_orbital_map": n in reg.pnp_frames}
        if n in reg.poses:
            C = reg.poses[n].C
            ground = dtm.sample(np.array([C[0]]), np.array([C[1]]))[0]
            row["altitude_m"] = float(C[2] - (ground if np.isfinite(ground) else z_ground))
        frame_rows.append(row)
    rows_cov = np.flatnonzero(covered.any(axis=1))
    cols_cov = np.flatnonzero(covered.any(axis=0))
    report = {
        "n_frames": len(names), "n_registered": len(reg.poses), "partial": bool(unregistered),
        "unregistered": unregistered, "reprojection_rms_px": reg.reprojection_rms_px,
        "n_control_frames": len(reg.control_rms_m), "n_control_points": n_ctl,
        "control_rms_m": float(ctl_m), "control_rms_px": float(ctl_px), "crs": orbital.crs.name,
        "ortho": {"res_m": grid.res_m, "shape": list(grid.shape), "covered_m2": float(covered.sum() * grid.res_m ** 2),
                  "footprint_m": [float(grid.x_west + cols_cov[0] * grid.res_m),
                                  float(grid.y_north - (rows_cov[-1] + 1) * grid.res_m),
                                  float(grid.x_west + (cols_cov[-1] + 1) * grid.res_m),
                                  float(grid.y_north - rows_cov[0] * grid.res_m)] if covered.any() else None,
                  "best_gsd_m": float(np.min(best_gsd))},
        "dem": {"res_m": dem_grid.res_m, "shape": list(dem_grid.shape),
                "supported_fraction": float((support > 0).mean())},
        "frames": frame_rows, "runtime_s": time.perf_counter() - t0, "cpu_s": time.process_time() - cpu0,
    }
    write_report(out_dir, report)
    log.info("ortho done: %d/%d frames registered, control RMS %.2f m, %.0f s", len(reg.poses), len(names),
             ctl_m, report["runtime_s"])
    return report
