"""A complete synthetic site on disk: truth DEM and craters, orbital NAC-like products, descent frames.

Layout (all rasters in ``catalog.crs.site_crs(lon0, lat0)``, map frame origin at the site centre):
``site.json``, ``truth/{dem.tif, albedo.tif, craters.parquet, boulders.parquet}``,
``orbital/{nac.tif, nac_coarse.tif, dtm.tif}``, ``descent/{frame_*.png, cameras.json}``.
"""
from __future__ import annotations

import dataclasses
import json
import logging
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd
from pyproj import CRS
from tqdm import tqdm

from catalog.crs import map_to_lonlat, site_crs
from sim.descent import DescentConfig, DescentRenderer, descent_trajectory
from sim.io import read_geotiff, write_geotiff, write_json, write_parquet, write_png
from sim.orbital import orbital_dtm, orbital_image
from sim.render import check_sun, render_ortho
from sim.terrain import Terrain, TerrainConfig, make_terrain

log = logging.getLogger(__name__)

SCHEMA_VERSION = 1


@dataclass(frozen=True)
class SiteConfig:
    """What ``python -m sim site`` builds (lengths in metres, angles in degrees)."""

    lon0_deg: float = 177.6            # site centre, planetocentric east longitude (Chang'e-4 area)
    lat0_deg: float = -45.46
    size_m: float = 1000.0
    res_m: float = 0.2                 # truth DEM resolution
    sun_azimuth_deg: float = 135.0     # clockwise from north, towards the sun
    sun_incidence_deg: float = 60.0
    nac_res_m: float = 0.5
    nac_coarse_res_m: float = 1.25
    dtm_res_m: float = 2.0
    seed: int = 0
    descent: DescentConfig = field(default_factory=DescentConfig)
    terrain: dict = field(default_factory=dict)    # scalar TerrainConfig overrides (restored from site.json)

    def terrain_config(self) -> TerrainConfig:
        """The TerrainConfig of this site (validates sizes and memory)."""
        known = {f.name for f in dataclasses.fields(TerrainConfig)} - {"size_m", "res_m"}
        unknown = set(self.terrain) - known
        if unknown:
            raise ValueError(f"terrain: unknown TerrainConfig field(s) {sorted(unknown)}")
        return TerrainConfig(size_m=self.size_m, res_m=self.res_m, **self.terrain)

    def validate(self) -> None:
        """Raise ValueError for bad parameters before any work is done."""
        self.terrain_config()
        check_sun(self.sun_azimuth_deg, self.sun_incidence_deg)
        site_crs(self.lon0_deg, self.lat0_deg)
        for name in ("nac_res_m", "nac_coarse_res_m", "dtm_res_m"):
            value = getattr(self, name)
            if not self.res_m <= value <= 0.25 * self.size_m:
                raise ValueError(f"{name}={value} must lie between res_m ({self.res_m}) and size_m / 4")
        self.descent.start_altitude(self.size_m)


def make_site(out_dir: str | Path, config: SiteConfig = SiteConfig()) -> dict:
    """Generate every file of a site under ``out_dir``; returns the site.json content."""
    config.validate()
    out = Path(out_dir)
    t0 = time.perf_counter()
    crs = site_crs(config.lon0_deg, config.lat0_deg)
    sun = {"SUN_AZIMUTH_DEG": config.sun_azimuth_deg, "SUN_INCIDENCE_DEG": config.sun_incidence_deg}
    terrain = make_terrain(config.terrain_config(), seed=config.seed)
    write_truth(out / "truth", terrain, crs)
    log.info("rendering orbital products")
    radiance = render_ortho(terrain.height, terrain.res_m, config.sun_azimuth_deg, config.sun_incidence_deg,
                            albedo=terrain.albedo)
    products = {}
    for name, res in (("nac", config.nac_res_m), ("nac_coarse", config.nac_coarse_res_m)):
        image, transform = orbital_image(terrain, res, config.sun_azimuth_deg, config.sun_incidence_deg,
                                         seed=config.seed + 101, radiance=radiance)
        write_geotiff(out / "orbital" / f"{name}.tif", image, transform, crs, tags={**sun, "RES_M": transform.a})
        products[name] = {"path": f"orbital/{name}.tif", "res_m": transform.a}
    del radiance
    dtm, transform = orbital_dtm(terrain, config.dtm_res_m, seed=config.seed + 202)
    write_geotiff(out / "orbital" / "dtm.tif", dtm, transform, crs, tags={**sun, "RES_M": transform.a})
    products["dtm"] = {"path": "orbital/dtm.tif", "res_m": transform.a}
    cameras = _write_descent(out / "descent", terrain, config)
    info = {
        "schema_version": SCHEMA_VERSION,
        "center_lon_deg": config.lon0_deg, "center_lat_deg": config.lat0_deg,
        "size_m": config.size_m, "res_m": config.res_m, "seed": config.seed,
        "bounds_m": list(terrain.bounds_m),
        "sun": {"azimuth_deg": config.sun_azimuth_deg, "incidence_deg": config.sun_incidence_deg},
        "crs": json.loads(crs.to_json()),
        "products": products,
        "truth": {"dem": "truth/dem.tif", "albedo": "truth/albedo.tif", "craters": "truth/craters.parquet",
                  "boulders": "truth/boulders.parquet", "n_craters": int(len(terrain.craters))},
        "descent": {"cameras": "descent/cameras.json", "n_frames": len(cameras["frames"]),
                    "altitude_start_m": cameras["frames"][0]["altitude_m"],
                    "altitude_end_m": cameras["frames"][-1]["altitude_m"]},
        "config": _jsonable(dataclasses.asdict(config)),
    }
    write_json(out / "site.json", info)
    log.info("site written to %s in %.1f s", out, time.perf_counter() - t0)
    return info


def write_truth(out: Path, terrain: Terrain, crs: CRS) -> None:
    """Truth files of a terrain into ``out``: dem.tif, albedo.tif, craters.parquet (with lon/lat), boulders.parquet."""
    write_geotiff(out / "dem.tif", terrain.height, terrain.transform, crs, tags={"UNITS": "m"})
    write_geotiff(out / "albedo.tif", terrain.albedo, terrain.transform, crs)
    craters = terrain.craters.copy()
    craters["lon_deg"], craters["lat_deg"] = map_to_lonlat(crs, craters.x_m.to_numpy(), craters.y_m.to_numpy())
    write_parquet(out / "craters.parquet", craters)
    write_parquet(out / "boulders.parquet", terrain.boulders)


def _write_descent(out: Path, terrain: Terrain, config: SiteConfig) -> dict:
    """descent/frame_*.png and cameras.json."""
    frames = descent_trajectory(terrain, config.descent, seed=config.seed + 303)
    renderer = DescentRenderer(terrain, config.sun_azimuth_deg, config.sun_incidence_deg, config.descent)
    for k, frame in enumerate(tqdm(frames, desc="descent frames", unit="frame")):
        write_png(out / frame.name, renderer.render(frame, seed=config.seed + 1000 + k))
    cameras = {
        "intrinsics": config.descent.intrinsics(),
        "model": "pinhole",
        "convention": "OpenCV camera (x right, y down, z forward); q_world_to_cam = [w, x, y, z] rotates map-frame"
                      " vectors into the camera frame; center_m in the map frame (z up, m above the datum)",
        "sun": {"azimuth_deg": config.sun_azimuth_deg, "incidence_deg": config.sun_incidence_deg},
        "exposure_if_full_scale": renderer.exposure,
        "frames": [f.to_json() for f in frames],
    }
    write_json(out / "cameras.json", cameras)
    return cameras


def _jsonable(obj):
    """dataclasses.asdict output with numpy scalars and tuples made JSON-friendly."""
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic):
        return obj.item()
    return obj


def load_terrain(site_dir: str | Path) -> Terrain:
    """Re-open a site's truth terrain (height, albedo, craters, boulders) written by make_site."""
    site_dir = Path(site_dir)
    meta_path = site_dir / "site.json"
    if not meta_path.is_file():
        raise FileNotFoundError(f"{meta_path}: not a sim site directory (no site.json)")
    meta = json.loads(meta_path.read_text())
    height, transform, _, _ = read_geotiff(site_dir / "truth" / "dem.tif")
    albedo, _, _, _ = read_geotiff(site_dir / "truth" / "albedo.tif")
    craters = pd.read_parquet(site_dir / "truth" / "craters.parquet")
    boulders = pd.read_parquet(site_dir / "truth" / "boulders.parquet")
    terrain_cfg = SiteConfig(size_m=meta["size_m"], res_m=meta["res_m"],
                             terrain=meta["config"].get("terrain", {})).terrain_config()
    return Terrain(height=height.astype(np.float32), albedo=albedo.astype(np.float32), res_m=float(transform.a),
                   x_west_m=float(transform.c), y_north_m=float(transform.f), craters=craters, boulders=boulders,
                   config=terrain_cfg, seed=int(meta["seed"]))
