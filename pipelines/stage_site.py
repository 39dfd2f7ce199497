"""The ``site`` stage: a synthetic site generated with the simulator (``sim.site.make_site``, what
``python -m sim site`` runs), or a real site's files.

Both end as ``build/NAME/site/site.json``; :func:`load_site_inputs` turns that folder into the paths and
geometry the later stages use. A real site's ``site.json`` records absolute paths to its files (they are
the stage's hashed inputs); a synthetic site's files live in the folder (``orbital/nac.tif`` etc.).
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import rasterio
from pyproj import CRS

from catalog.atomic import write_text_atomic
from catalog.crs import require_lunar
from pipelines.stage_config import SiteSpec
from pipelines.stages import StageContext

SITE_JSON = "site.json"


def sim_site_config(spec: SiteSpec):
    """``sim.site.SiteConfig`` of a synthetic site: ``[site.sim]`` keys are its fields (``descent`` a
    table of ``sim.descent.DescentConfig`` fields), the seed comes from ``[site] seed``."""
    from sim.descent import DescentConfig
    from sim.site import SiteConfig

    args = dict(spec.sim_args)
    if "descent" in args:
        args["descent"] = DescentConfig(**args["descent"])
    names = {f.name for f in dataclasses.fields(SiteConfig)}
    unknown = sorted(set(args) - names)
    if unknown:
        raise ValueError(f"[site.sim]: unknown keys {unknown}; allowed: {sorted(names - {'seed'})}")
    return SiteConfig(seed=spec.seed, **args)


def real_site_files(spec: SiteSpec) -> tuple[Path, ...]:
    """Every input file of a real site (hashed by the stage runner); empty for a synthetic site."""
    if spec.kind != "real":
        return ()
    files = [Path(p) for p in (spec.orbital_image, spec.orbital_dem, spec.truth_craters) if p]
    if spec.descent_dir:
        files += sorted(p for p in Path(spec.descent_dir).rglob("*") if p.is_file())
    return tuple(files)


def run_site(spec: SiteSpec, ctx: StageContext) -> dict[str, Any]:
    """Stage body: generate (synthetic) or describe (real) the site in ``ctx.out_dir``."""
    if spec.kind == "synthetic":
        from sim.site import make_site

        make_site(ctx.out_dir, sim_site_config(spec))
    else:
        record = {"kind": "real", "name": spec.name, "lon_deg": spec.lon_deg, "lat_deg": spec.lat_deg,
                  "sun_azimuth_deg": spec.sun_azimuth_deg, "sun_incidence_deg": spec.sun_incidence_deg,
                  "orbital_image": spec.orbital_image, "orbital_dem": spec.orbital_dem,
                  "descent_dir": spec.descent_dir, "truth_craters": spec.truth_craters}
        write_text_atomic(ctx.out_dir / SITE_JSON, json.dumps(record, indent=1))
    inputs = load_site_inputs(ctx.out_dir)
    return {"kind": spec.kind, "extent_m": list(inputs.extent_m), "has_descent": inputs.descent_dir is not None,
            "has_truth": inputs.truth_craters is not None}


@dataclass(frozen=True)
class SiteInputs:
    """Resolved inputs of a site: rasters in the site CRS (metres), sun geometry (degrees)."""

    site_dir: Path
    crs: CRS
    extent_m: tuple[float, float, float, float]
    orbital_image: Path
    orbital_dem: Path
    sun_azimuth_deg: float | None
    sun_incidence_deg: float | None
    descent_dir: Path | None
    truth_craters: Path | None


def _first(mapping: dict[str, Any], *keys: str) -> Any:
    """First present key of ``mapping``; keys may be dotted paths into nested dicts."""
    for key in keys:
        value: Any = mapping
        for part in key.split("."):
            value = value.get(part) if isinstance(value, dict) else None
        if value is not None:
            return value
    return None


def load_site_inputs(site_dir: str | Path) -> SiteInputs:
    """Read ``site_dir/site.json`` (and the orbital image's georeferencing) into :class:`SiteInputs`."""
    site_dir = Path(site_dir)
    path = site_dir / SITE_JSON
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: site description not found") from None
    except ValueError as exc:
        raise ValueError(f"{path}: invalid JSON ({exc})") from None

    def local(key: str, default: str | None) -> Path | None:
        value = record.get(key) or default
        if value is None:
            return None
        p = Path(value)
        return p if p.is_absolute() else site_dir / p

    orbital_image = local("orbital_image", "orbital/nac.tif")
    orbital_dem = local("orbital_dem", "orbital/dtm.tif")
    descent = local("descent_dir", "descent" if record.get("kind") != "real" else None)
    truth = local("truth_craters", "truth/craters.parquet" if record.get("kind") != "real" else None)
    with rasterio.open(orbital_image) as src:
        crs = require_lunar(src.crs.to_wkt() if src.crs else None, str(orbital_image))
        extent = tuple(float(v) for v in src.bounds)
        tags = src.tags()
    sun_az = _first(record, "sun_azimuth_deg", "sun.azimuth_deg", "sun_az_deg")
    sun_inc = _first(record, "sun_incidence_deg", "sun.incidence_deg", "sun_inc_deg")
    sun_az = sun_az if sun_az is not None else _first(tags, "sun_azimuth_deg", "SUN_AZIMUTH_DEG")
    sun_inc = sun_inc if sun_inc is not None else _first(tags, "sun_incidence_deg", "SUN_INCIDENCE_DEG")
    return SiteInputs(
        site_dir=site_dir, crs=crs, extent_m=extent, orbital_image=orbital_image, orbital_dem=orbital_dem,
        sun_azimuth_deg=None if sun_az is None else float(sun_az),
        sun_incidence_deg=None if sun_inc is None else float(sun_inc),
        descent_dir=descent if descent is not None and (descent / "cameras.json").is_file() else None,
        truth_craters=truth if truth is not None and truth.is_file() else None,
    )
