"""Crater depth from a DEM, for craters the detector left without one.

Depths come from :func:`catalog.detect.measure.dtm_depths` on each DEM at its own resolution: the rim-to-floor
reading for craters the DEM resolves, a fit of a PSF-blurred crater profile for the others (see
:mod:`catalog.detect.depth_fit`). The DEM's point-spread function is taken from its ``PSF_SIGMA_M`` tag when it
has one, else estimated from the craters on it, else none (depths as the DEM shows them). DEMs are tried in order (e.g. the 0.2 m ortho DEM,
then the orbital DTM); a crater gets the first DEM in which it spans ``min_dem_px`` pixels and is measured.
"""
from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import rasterio

from catalog.detect.depth_fit import estimate_psf_sigma
from catalog.detect.measure import MeasureConfig, dtm_depths
from pipelines.stage_config import DepthConfig

LOG = logging.getLogger(__name__)
#: GeoTIFF tag with the DEM's effective Gaussian PSF sigma, metres (optional)
PSF_TAG = "PSF_SIGMA_M"


def _psf_sigma_px(tags: dict, res_m: float, height_px: np.ndarray, circles: np.ndarray, path: Path,
                  config: MeasureConfig) -> float:
    """The DEM's PSF sigma in its pixels: from its tag, else estimated from the craters, else
    ``config.depth_fit.psf_default_px`` (0: depths as the DEM shows them)."""
    if PSF_TAG in tags:
        try:
            return float(tags[PSF_TAG]) / res_m
        except ValueError:
            raise ValueError(f"{path}: tag {PSF_TAG}={tags[PSF_TAG]!r} is not a number of metres") from None
    estimated = estimate_psf_sigma(height_px, circles, config.depth_fit)
    if estimated is None:
        LOG.warning("%s: no %s tag and too few craters to estimate the PSF; depths not corrected for its blur",
                    path, PSF_TAG)
        return config.depth_fit.psf_default_px
    return estimated


def dem_depth_measurements(x_m: np.ndarray, y_m: np.ndarray, diameter_m: np.ndarray, dem_path: str | Path,
                           config: DepthConfig, measure: MeasureConfig | None = None) -> pd.DataFrame:
    """Depth of each crater (map frame, metres) measured in one DEM: columns ``depth_m``, ``sigma_depth_m`` (NaN
    where the crater spans fewer than ``config.min_dem_px`` pixels, lies outside or on nodata, or could not be
    measured) and ``method`` (:attr:`catalog.detect.measure.Depths.source`). ``measure``: the measurement
    settings (default :class:`MeasureConfig`; its PSF is replaced by the DEM's)."""
    measure = measure if measure is not None else MeasureConfig()
    path = Path(dem_path)
    with rasterio.open(path) as dem:
        height = dem.read(1, masked=True).astype(np.float64).filled(np.nan)
        inverse, res, tags = ~dem.transform, float(dem.res[0]), dem.tags()
    cols, rows = inverse @ (np.asarray(x_m, float), np.asarray(y_m, float))
    circles = np.column_stack([cols - 0.5, rows - 0.5, np.asarray(diameter_m, float) / res])  # pixel centres
    height_px = (height / res).astype(np.float32)
    big = circles[:, 2] >= config.min_dem_px
    depth, sigma = np.full(len(circles), np.nan), np.full(len(circles), np.nan)
    source = np.full(len(circles), "", object)
    if big.any():
        psf = _psf_sigma_px(tags, res, height_px, circles[big], path, measure)
        LOG.info("%s: PSF sigma %.2f px for %d craters", path.name, psf, int(big.sum()))
        measured = dtm_depths(height_px, circles[big], replace(measure, depth_fit=replace(measure.depth_fit,
                                                                                           psf_sigma_px=psf)))
        depth[big], sigma[big] = measured.depth_px * res, measured.sigma_px * res
        source[big] = measured.source
    return pd.DataFrame({"depth_m": depth, "sigma_depth_m": sigma, "method": source})


def dem_depths(x_m: np.ndarray, y_m: np.ndarray, diameter_m: np.ndarray, dem_path: str | Path,
               config: DepthConfig) -> np.ndarray:
    """Depth (m) of each crater measured in one DEM; NaN where too small for it, outside or on nodata."""
    return dem_depth_measurements(x_m, y_m, diameter_m, dem_path, config)["depth_m"].to_numpy()


def fill_depths(craters: pd.DataFrame, dems: Sequence[tuple[str | Path, float]], config: DepthConfig) -> pd.DataFrame:
    """Fill NaN ``depth_m`` (and its ``sigma_depth_m``) from ``dems`` = [(path, vertical 1-sigma m), ...]
    in priority order. Sigma: the rim and floor noise (vertical sigma x sqrt 2) for rim-to-floor readings, the
    fit's sigma (at least that) for model-based depths.
    Adds ``depth_source`` (the DEM file name, "detector" or "")."""
    out = craters.copy()
    for column in ("depth_m", "sigma_depth_m"):
        out[column] = out[column].astype(np.float64) if column in out else np.nan
    source = np.where(np.isfinite(out.depth_m.to_numpy(float)), "detector", "").astype(object)
    for path, vertical_sigma in dems:
        todo = ~np.isfinite(out.depth_m.to_numpy(float))
        if not todo.any():
            break
        measured = dem_depth_measurements(out.x_m.to_numpy()[todo], out.y_m.to_numpy()[todo],
                                          out.diameter_m.to_numpy()[todo], path, config)
        depth = measured["depth_m"].to_numpy()
        found = np.isfinite(depth)
        got = np.flatnonzero(todo)[found]
        out.loc[out.index[got], "depth_m"] = depth[found]
        noise = vertical_sigma * np.sqrt(2.0)  # rim and floor each carry the noise
        model = measured["method"].to_numpy()[found] == "model"
        fitted_sigma = measured["sigma_depth_m"].to_numpy()[found]
        out.loc[out.index[got], "sigma_depth_m"] = np.where(model, np.maximum(fitted_sigma, noise), noise)
        source[got] = Path(path).name
    out["depth_source"] = source
    return out
