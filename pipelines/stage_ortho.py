"""The ``ortho`` stage (descent SfM ortho-mosaic via ``catalog.ortho``) and its coverage mask."""
from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import rasterio

from pipelines.stage_site import SiteInputs
from pipelines.stages import StageContext

ORTHO_TIF, ORTHO_DEM_TIF, COVERAGE_TIF = "ortho.tif", "dem.tif", "coverage.tif"
OrthoBuilder = Callable[[Path, Path, Path, Path, Mapping[str, Any]], Mapping[str, Any]]


def build_ortho_default(frames_dir: Path, orbital_tif: Path, dtm_tif: Path, out_dir: Path,
                        params: Mapping[str, Any]) -> Mapping[str, Any]:
    """``catalog.ortho.build_ortho`` with ``OrthoConfig(**params)``; returns its report."""
    from catalog.ortho import OrthoConfig, build_ortho

    return build_ortho(frames_dir, orbital_tif, dtm_tif, out_dir, nested_dataclass(OrthoConfig, params, "[ortho]"))


def nested_dataclass(cls: type, params: Mapping[str, Any], where: str) -> Any:
    """``cls(**params)`` where sub-tables of ``params`` become the dataclasses of the matching fields
    (so ``[ortho.features]`` fills ``OrthoConfig.features``); ``ValueError`` naming ``where`` on bad keys."""
    kwargs = {}
    defaults = {f.name: f for f in dataclasses.fields(cls)}
    for key, value in params.items():
        field = defaults.get(key)
        if field is None:
            raise ValueError(f"{where}: unknown key {key!r}; allowed: {sorted(defaults)}")
        sub = field.default_factory() if field.default_factory is not dataclasses.MISSING else field.default
        if isinstance(value, dict) and dataclasses.is_dataclass(sub):
            value = nested_dataclass(type(sub), value, f"{where}.{key}")
        kwargs[key] = value
    return cls(**kwargs)


def run_ortho(inputs: SiteInputs, params: Mapping[str, Any], ctx: StageContext,
              builder: OrthoBuilder = build_ortho_default) -> dict[str, Any]:
    """Stage body: the ortho-mosaic of the descent frames, or nothing when the site has none."""
    if inputs.descent_dir is None:
        return {"has_ortho": False}
    report = builder(inputs.descent_dir, inputs.orbital_image, inputs.orbital_dem, ctx.out_dir, params)
    missing = [n for n in (ORTHO_TIF, ORTHO_DEM_TIF, COVERAGE_TIF) if not (ctx.out_dir / n).is_file()]
    if missing:
        raise RuntimeError(f"ortho builder wrote no {missing} in {ctx.out_dir}")
    scalars = {k: v for k, v in dict(report or {}).items() if isinstance(v, (int, float, str, bool))}
    return {"has_ortho": True, **scalars}


def has_ortho(ortho_dir: Path) -> bool:
    """True when the ortho stage produced a mosaic."""
    return (ortho_dir / ORTHO_TIF).is_file()


def coverage_sampler(ortho_dir: Path) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """``f(x_m, y_m) -> bool array``: True where the ortho covers the point (always False without one)."""
    if not has_ortho(ortho_dir):
        return lambda x, y: np.zeros(np.shape(x), dtype=bool)
    with rasterio.open(ortho_dir / COVERAGE_TIF) as src:
        mask = src.read(1) > 0
        inverse = ~src.transform

    def covered(x_m: np.ndarray, y_m: np.ndarray) -> np.ndarray:
        cols, rows = inverse @ (np.asarray(x_m, float), np.asarray(y_m, float))
        cols, rows = np.floor(cols).astype(int), np.floor(rows).astype(int)
        inside = (rows >= 0) & (rows < mask.shape[0]) & (cols >= 0) & (cols < mask.shape[1])
        out = np.zeros(np.shape(cols), dtype=bool)
        out[inside] = mask[rows[inside], cols[inside]]
        return out

    return covered


def fully_covered(covered: Callable[[np.ndarray, np.ndarray], np.ndarray], x_m: np.ndarray, y_m: np.ndarray,
                  diameter_m: np.ndarray, n_rim: int = 8) -> np.ndarray:
    """True for craters whose centre and ``n_rim`` rim points all lie in the coverage (metres), so a
    crater cut by the mosaic edge is not reported with a truncated outline."""
    x_m, y_m, radius = (np.asarray(v, float) for v in (x_m, y_m, np.asarray(diameter_m, float) / 2))
    ok = covered(x_m, y_m)
    for angle in np.linspace(0.0, 2.0 * np.pi, n_rim, endpoint=False):
        ok &= covered(x_m + radius * np.cos(angle), y_m + radius * np.sin(angle))
    return ok
