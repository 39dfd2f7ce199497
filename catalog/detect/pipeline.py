"""``detect_craters``: every detector on one raster, fused, measured, in pixel and map coordinates.

Inputs share one pixel grid (row 0 = north). Map coordinates come from ``transform`` and ``crs``
(metres of the CRS) or, for plain rasters, from the pixel grid (``x_m = (col + 0.5) * res``,
``y_m = -(row + 0.5) * res``). Diameters are ground metres along a column (true scale even on
equirectangular grids, whose rows are handled as anisotropic pixels).
"""
from __future__ import annotations

import functools
import logging
from concurrent.futures import Executor, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import pandas as pd
from affine import Affine
from pyproj import CRS

from catalog.detect.classical_dem import DemDetectorConfig, detect_dem_craters
from catalog.detect.classical_image import ImageDetectorConfig, detect_image_craters
from catalog.detect.fusion import LABEL_SEPARATOR, FusionConfig, fuse
from catalog.detect.global_dem import GlobalDemConfig, detect_global_dem_craters
from catalog.detect.grid import MIN_X_SCALE, PixelGrid
from catalog.detect.measure import Depths, MeasureConfig, combine_depths, dtm_depths, shadow_depths
from catalog.detect.rim import ImageRimConfig, fit_image_rims
from catalog.detect.scale_space import pyramid
from catalog.detect.shadow_length import measure_shadow_lengths

LOG = logging.getLogger(__name__)

METHODS = ("fused", "cnn", "classical")
OUTPUT_COLUMNS = ["image_col_px", "image_row_px", "image_diameter_px", "x_m", "y_m", "diameter_m", "depth_m",
                  "sigma_xy_m", "sigma_diameter_m", "sigma_depth_m", "confidence", "detector", "geometry_source"]
#: ``geometry_source`` suffix of circles refined by the image rim fit (e.g. "cnn+image_rim")
IMAGE_RIM_SUFFIX = "+image_rim"
LONLAT_COLUMNS = ["lon_deg", "lat_deg"]


@dataclass(frozen=True)
class LowSunCut:
    """A stricter confidence cut for images lit from near the horizon, where the image detectors report
    shadow-cast features that the crater labels do not count.

    On the real NAC tiles the fused detections' precision splits by the sun incidence (estimated from the image
    when not given): 0.62-0.69 on the four tiles lit at 81-84 deg, 0.82-0.91 on the eight at 65-77 deg; on a
    synthetic site at 80.6 deg the "nac" network's precision is 0.71 against 0.86 at 78 deg. The cut was chosen
    on the ten NAC training tiles (three of them low-sun; fused F1 0.812 -> 0.818 at 0.5, 0.818 at 0.6) and
    confirmed on the two validation tiles (0.796 -> 0.807; docs/benchmarks/detect_cnn.md, round 16).

    incidence_deg: images lit at a larger incidence (degrees from the zenith) get the cut (80: the eight
        high-sun tiles reach 76.9, the four low-sun ones start at 81.0). Without sun metadata the incidence is the
        image detector's estimate, which reads it from the image's contrast under a typical-slope prior
        (``shading.estimate_sun_incidence``, +-10 deg): the NAC figures above are on that scale.
    min_confidence: the fused confidence a detection needs there (0.5).
    label_styles: CNN label styles the cut applies to (("nac",): the "visible" network's precision does not
        drop at low sun, and the cut costs its F1 on the synthetic site at 80.6 deg, 0.843 -> 0.837).
    """

    incidence_deg: float = 80.0
    min_confidence: float = 0.5
    label_styles: tuple[str, ...] = ("nac",)

    def applies(self, incidence_deg: float | None, label_style: str) -> bool:
        """Whether an image lit at ``incidence_deg`` (None: unknown), detected in ``label_style``, gets the cut."""
        return incidence_deg is not None and incidence_deg > self.incidence_deg and label_style in self.label_styles


@dataclass(frozen=True)
class DetectConfig:
    """Configuration of the whole detection.

    dem / image / fusion / measure: the stages' settings.
    global_dem: detector for global (360-degree) bin-averaged grids such as LOLA LDEM: circle hypotheses from
        the scale space scored by a small learned polar-profile network (see ``catalog.detect.global_dem``;
        trained on LDEM_4 0-90 E vs Head 2010, 90-180 E held out).
    cnn_weights: CNN weights file; None = ``catalog.detect.cnn.DEFAULT_WEIGHTS``.
    cnn_label_style: which craters the CNN reports (``catalog.detect.label_styles``): "nac" (default)
        those the human NAC labellers count, "visible" also the faint ones that the synthetic sites' visible-truth
        rule counts (apparent depth / D >= 0.05); the weights must have that style.
    cnn_flip_tta: accuracy-vs-speed switch of the CNN: test-time augmentation over symmetries of the image
        (flips and transposes, ``InferenceConfig.tta_*`` of the weights) (True; on the NAC validation tiles fused
        F1 0.800 against 0.771 without, for ~6x the CNN time, see docs/benchmarks/detect_cnn.md).
    cnn_threads: torch threads of each CNN network pass (1: on this kind of machine a second torch thread
        mostly idles; the cores are used by ``workers`` instead).
    workers: threads of the detection (2, the cores of the machine it was tuned on): the classical detectors
        are one task and every CNN network pass (one per inference tile and test-time symmetry) another, all
        on one pool, so both cores stay busy until the last pass (torch, OpenCV and NumPy release the GIL); the
        image rim fit after fusion splits the craters over as many threads; the results do not depend on it
        (docs/benchmarks/detect_cnn.md, round 4).
    cnn_beside_classical: queue the CNN passes behind the classical task, so they run beside it (True); False
        runs the whole CNN first.
    cnn_candidate_confidence: the CNN reports detections from this calibrated confidence (0.2); those
        under ``fusion.cnn_solo_min_confidence`` survive only when a classical detector confirms them
        (tuned on NAC training tiles and sim seeds 100-102).
    min_confidence: detections below this fused confidence are dropped (0.0: keep all).
    default_sigma_xy / default_sigma_diameter: sigmas, as fractions of the diameter, for detectors
        that give none (the CNN): 0.05 and 0.08 (assumed, of the order of the matching tolerance / 3).
    min_sigma_px: floor of the position and diameter sigmas, pixels (0.3).
    wrap_pad_fraction: global (360-degree) grids are padded by this fraction of their width on
        each side, so craters crossing the date line are whole (0.125).
    image_rim: rim fit in the image that refines each fused circle (method "fused"); a refined circle's
        ``geometry_source`` gains "+image_rim". None = no refinement. On sim tuning seeds 10-15 it cut the
        median diameter error of fused circles from 7.7 % to 3.7 % (F1 on the visible truth 0.725 -> 0.732).
    image_rim_needs_sun: refine only when the caller gives the sun azimuth (True). On the four NAC tuning
        tiles (sun estimated from the image) the fitted crests came out ~2 % smaller than the human labels
        and F1 fell from 0.775 to 0.698, so images without sun metadata keep the detectors' circles.
    low_sun: the stricter confidence cut of images lit from near the horizon (:class:`LowSunCut`; None: none).
        It applies where the CNN ran and the sun incidence is known: method "fused" (given, or estimated by the
        image detector) and "cnn" with ``sun_incidence_deg``.
    """

    dem: DemDetectorConfig = field(default_factory=DemDetectorConfig)
    global_dem: GlobalDemConfig = field(default_factory=GlobalDemConfig)
    image: ImageDetectorConfig = field(default_factory=ImageDetectorConfig)
    fusion: FusionConfig = field(default_factory=FusionConfig)
    measure: MeasureConfig = field(default_factory=MeasureConfig)
    cnn_weights: Path | None = None
    cnn_label_style: str = "nac"
    cnn_flip_tta: bool = True
    cnn_threads: int = 1
    workers: int = 2
    cnn_beside_classical: bool = True
    cnn_candidate_confidence: float = 0.2
    min_confidence: float = 0.0
    default_sigma_xy: float = 0.05
    default_sigma_diameter: float = 0.08
    min_sigma_px: float = 0.3
    wrap_pad_fraction: float = 0.125
    image_rim: ImageRimConfig | None = field(default_factory=ImageRimConfig)
    image_rim_needs_sun: bool = True
    low_sun: LowSunCut | None = field(default_factory=LowSunCut)


@functools.lru_cache(maxsize=4)
def load_cnn(weights: Path | None = None, threads: int | None = None,
             label_style: str = "nac") -> tuple[object | None, str]:
    """``(CnnDetector, "")`` for ``weights`` (None = the default weights) in ``label_style`` using ``threads``
    torch threads (None: torch's default), or ``(None, reason)`` when the CNN module or its weights are missing.
    Cached, so a missing CNN is looked for (and logged) once. ValueError when the weights lack ``label_style``."""
    try:
        from catalog.detect.cnn import DEFAULT_WEIGHTS, CnnDetector  # torch is heavy: import on first use
    except ImportError as exc:
        reason = f"catalog.detect.cnn cannot be imported ({exc})"
    else:
        path = Path(weights) if weights is not None else DEFAULT_WEIGHTS
        if path.is_file():
            return CnnDetector(path, threads=threads, label_style=label_style), ""
        reason = f"{path}: CNN weights not found (run `make train`)"
    LOG.warning("CNN detector unavailable: %s; method 'fused' uses the classical detectors only", reason)
    return None, reason


def _run_cnn(image: np.ndarray, resolution_m: float, config: DetectConfig, required: bool,
             executor: Executor | None = None) -> pd.DataFrame | None:
    """CNN detections, its network passes run on ``executor`` (None: here), or None when the CNN is unavailable
    and not ``required`` (ValueError when it is)."""
    detector, reason = load_cnn(config.cnn_weights, config.cnn_threads, config.cnn_label_style)
    if detector is None:
        if required:
            raise ValueError(f"method: 'cnn' is unavailable ({reason})")
        return None
    detector.config = replace(detector.config, flip_tta=config.cnn_flip_tta,
                              min_confidence=config.cnn_candidate_confidence)
    return detector.detect(image, resolution_m, executor=executor)


def _detect_classical(image: np.ndarray | None, dem: np.ndarray | None, grid: PixelGrid,
                      sun_azimuth_deg: float | None, sun_incidence_deg: float | None, config: DetectConfig
                      ) -> tuple[dict[str, pd.DataFrame], float | None, float | None]:
    """The classical detectors' tables ("shadow" on the image, "dem" on the DEM, for those given) and the sun
    azimuth and incidence (degrees) the image detector used (the given ones without an image). One after the
    other: the rim fits inside them are not thread-safe (they switch the global warning filters)."""
    tables: dict[str, pd.DataFrame] = {}
    azimuth, incidence = sun_azimuth_deg, sun_incidence_deg
    if image is not None:
        found = detect_image_craters(image, sun_azimuth_deg, sun_incidence_deg, config.image)
        tables["shadow"] = found.craters
        azimuth, incidence = found.sun_azimuth_deg, found.sun_incidence_deg
    if dem is not None:
        tables["dem"] = _detect_dem(dem, grid, config)
    return tables, azimuth, incidence


def _dem_height_px(dem: np.ndarray, grid: PixelGrid) -> tuple[np.ndarray, np.ndarray | None]:
    """DEM in pixel-height units with unsearchable (polar) rows blanked, and the clipped x_scale."""
    height = np.asarray(dem, np.float32) / np.float32(grid.resolution_m)
    if grid.x_scale is None:
        return height, None
    height = height.copy()
    height[~grid.searchable_rows()] = np.nan
    return height, np.maximum(grid.x_scale, MIN_X_SCALE)


def _detect_dem(dem: np.ndarray, grid: PixelGrid, config: DetectConfig) -> pd.DataFrame:
    """DEM detector on the grid, with wrap-around padding for global grids."""
    height, x_scale = _dem_height_px(dem, grid)
    pad = int(round(config.wrap_pad_fraction * height.shape[1])) if grid.wraps else 0
    if pad:
        height = np.pad(height, ((0, 0), (pad, pad)), mode="wrap")
    if grid.wraps:
        found = detect_global_dem_craters(height, config.global_dem, x_scale=x_scale, source="dem",
                                          resolution_m=grid.resolution_m)
    else:
        found = detect_dem_craters(height, config.dem, x_scale=x_scale, source="dem", resolution_m=grid.resolution_m)
    if pad:
        found["image_col_px"] -= pad
        inside = (found["image_col_px"] >= -0.5) & (found["image_col_px"] < grid.shape[1] - 0.5)
        found = found[inside].reset_index(drop=True)
    return found


def _shadow_lengths(fused: pd.DataFrame, image: np.ndarray | None, azimuth: float | None,
                    config: DetectConfig) -> np.ndarray:
    """Shadow lengths (pixels): the shadow detector's where it measured one, else measured in the image."""
    length = fused.get("shadow_length_px", pd.Series(np.nan, index=fused.index)).to_numpy(float).copy()
    todo = ~np.isfinite(length)
    if image is not None and azimuth is not None and todo.any():
        circles = fused.loc[todo, ["image_col_px", "image_row_px", "image_diameter_px"]].to_numpy(float)
        length[todo] = measure_shadow_lengths(image, circles, azimuth, config.measure.shadow_length)
    return length


def depth_prior_covariates(fused: pd.DataFrame) -> np.ndarray:
    """What the d/D prior of DTM depths depends on, per fused detection (k, 2): the logit of its confidence and
    whether the image's shadow detector found it (1 / 0). Faint craters are both shallower and found with lower
    confidence, and mostly by the CNN alone (sim tuning sites 10-15: median true ln(d/D) -2.74 under confidence
    0.5, -2.24 over 0.9; -2.61 CNN-only against -2.28 with the shadow detector)."""
    confidence = np.clip(fused["confidence"].to_numpy(float), 1e-3, 1.0 - 1e-3)
    by_shadow = ["shadow" in str(label).split(LABEL_SEPARATOR) for label in fused["detector"]]
    return np.column_stack([np.log(confidence / (1.0 - confidence)), np.asarray(by_shadow, float)])


def _measure_depths(fused: pd.DataFrame, dem: np.ndarray | None, image: np.ndarray | None, grid: PixelGrid,
                    azimuth: float | None, incidence: float | None, incidence_known: bool,
                    config: DetectConfig) -> tuple[np.ndarray, np.ndarray]:
    """Depth and sigma (pixel units): the inverse-variance combination of the DTM and shadow depths where both
    exist (independent errors: heights against image brightness), else whichever exists."""
    measured = Depths(np.full(len(fused), np.nan), np.full(len(fused), np.nan))
    if dem is not None and len(fused):
        height, x_scale = _dem_height_px(dem, grid)
        filled = np.where(np.isfinite(height), height, np.nanmedian(height)).astype(np.float32)
        circles = fused[["image_col_px", "image_row_px", "image_diameter_px"]].to_numpy(float)
        cut = config.measure.site_statistics_min_confidence
        reference = None if cut is None else fused["confidence"].to_numpy(float) >= cut
        measured = dtm_depths(pyramid(filled, 12), circles, config.measure, x_scale=x_scale, reference=reference,
                              covariates=depth_prior_covariates(fused))
    if incidence is not None and len(fused):
        from_shadow = shadow_depths(fused["image_diameter_px"].to_numpy(float),
                                    _shadow_lengths(fused, image, azimuth, config), incidence, incidence_known,
                                    config.measure)
        measured = combine_depths(measured, from_shadow, config.measure)
    return measured.depth_px, measured.sigma_px


def _refine_in_image(fused: pd.DataFrame, image: np.ndarray, azimuth: float, config: ImageRimConfig,
                     workers: int = 1) -> pd.DataFrame:
    """Fused craters with their circle (and its sigmas) replaced by the image rim fit where it was accepted
    (fitted on ``workers`` threads)."""
    circles = fused[["image_col_px", "image_row_px", "image_diameter_px"]].to_numpy(float)
    fit = fit_image_rims(image, circles, azimuth, config, workers=workers)
    out = fused.copy()
    ok = fit.ok
    out.loc[ok, "image_col_px"], out.loc[ok, "image_row_px"] = fit.col[ok], fit.row[ok]
    out.loc[ok, "image_diameter_px"] = fit.diameter_px[ok]
    out.loc[ok, "sigma_xy_px"], out.loc[ok, "sigma_diameter_px"] = fit.sigma_centre_px[ok], fit.sigma_diameter_px[ok]
    out.loc[ok, "geometry_source"] = out.loc[ok, "geometry_source"].astype(str) + IMAGE_RIM_SUFFIX
    LOG.debug("image rim fit refined %d of %d circles", int(ok.sum()), len(out))
    return out


def _empty_output(with_lonlat: bool) -> pd.DataFrame:
    columns = OUTPUT_COLUMNS + (LONLAT_COLUMNS if with_lonlat else [])
    out = pd.DataFrame({c: pd.Series(dtype=float) for c in columns})
    for c in ("detector", "geometry_source"):
        out[c] = out[c].astype(object)
    return out


def _check_inputs(image: np.ndarray | None, dem: np.ndarray | None, method: str) -> tuple[int, int]:
    if method not in METHODS:
        raise ValueError(f"method: expected one of {METHODS}, got {method!r}")
    if image is None and dem is None:
        raise ValueError("image: give an image, a DEM or both")
    if method == "cnn" and image is None:
        raise ValueError("method: 'cnn' needs an image")
    shapes = {name: np.shape(a) for name, a in (("image", image), ("dem", dem)) if a is not None}
    for name, shape in shapes.items():
        if len(shape) != 2 or min(shape) < 16:
            raise ValueError(f"{name}: expected a 2-D raster of at least 16 x 16 pixels, got shape {shape}")
    if len(set(shapes.values())) > 1:
        raise ValueError(f"dem: shape {shapes['dem']} differs from the image's {shapes['image']}; resample it first")
    return next(iter(shapes.values()))


def detect_craters(image: np.ndarray | None = None, dem: np.ndarray | None = None,
                   resolution_m: float | None = None, sun_azimuth_deg: float | None = None,
                   sun_incidence_deg: float | None = None, method: str = "fused", transform: Affine | None = None,
                   crs: CRS | str | None = None, config: DetectConfig = DetectConfig()) -> pd.DataFrame:
    """Detect and measure craters on an orbital image and/or a DEM (heights in metres) on one grid.

    ``resolution_m``: metres per pixel (required without ``transform``/``crs``; else checked against
    them). Sun angles in degrees (azimuth clockwise from north towards the sun, incidence from the
    zenith), estimated from the image when None. ``method``: "fused" (CNN + classical; classical
    only, with a warning, when the CNN is unavailable), "cnn" or "classical". Returns
    :data:`OUTPUT_COLUMNS` (+ ``lon_deg, lat_deg`` when ``crs`` is given), one row per crater,
    sorted by decreasing confidence; ``depth_m`` is NaN where it could not be measured.
    """
    shape = _check_inputs(image, dem, method)
    grid = PixelGrid.build(shape, resolution_m=resolution_m, transform=transform, crs=crs)
    with_lonlat = grid.crs is not None
    tables: dict[str, pd.DataFrame] = {}
    azimuth, incidence = sun_azimuth_deg, sun_incidence_deg
    if dem is not None and not np.isfinite(dem).any():
        raise ValueError("dem: no valid (finite) heights")
    image = None if image is None else np.asarray(image)
    run_cnn = image is not None and method in ("fused", "cnn")
    with ThreadPoolExecutor(max_workers=config.workers) as pool:
        cnn = _run_cnn(image, grid.resolution_m, config, method == "cnn", pool) \
            if run_cnn and not config.cnn_beside_classical else None
        classical = pool.submit(_detect_classical, image, dem, grid, sun_azimuth_deg, sun_incidence_deg, config) \
            if method in ("fused", "classical") else None
        if run_cnn and config.cnn_beside_classical:  # its network passes queue behind the classical task
            cnn = _run_cnn(image, grid.resolution_m, config, method == "cnn", pool)
        if classical is not None:
            tables, azimuth, incidence = classical.result()
    if cnn is not None:
        tables = {"cnn": cnn, **tables}
    fused = fuse(tables, config.fusion)
    if len(fused) == 0:
        return _empty_output(with_lonlat)
    min_confidence = config.min_confidence
    if cnn is not None and config.low_sun is not None and config.low_sun.applies(incidence, config.cnn_label_style):
        min_confidence = max(min_confidence, config.low_sun.min_confidence)
        LOG.info("sun incidence %.1f deg > %.0f deg: detections need confidence >= %.2f", incidence,
                 config.low_sun.incidence_deg, min_confidence)
    fused = fused[fused["confidence"] >= min_confidence].reset_index(drop=True)
    sun_for_rim = sun_azimuth_deg if config.image_rim_needs_sun else azimuth
    if method == "fused" and image is not None and sun_for_rim is not None and config.image_rim is not None \
            and len(fused):
        fused = _refine_in_image(fused, image, sun_for_rim, config.image_rim, config.workers)
    depth_px, sigma_depth_px = _measure_depths(fused, dem, image, grid, azimuth, incidence,
                                               sun_incidence_deg is not None, config)
    diameter_px = fused["image_diameter_px"].to_numpy(float)
    floor = config.min_sigma_px
    sigma_xy_px = fused.get("sigma_xy_px", pd.Series(np.nan, index=fused.index)).to_numpy(float)
    sigma_d_px = fused.get("sigma_diameter_px", pd.Series(np.nan, index=fused.index)).to_numpy(float)
    sigma_xy_px = np.maximum(np.where(np.isfinite(sigma_xy_px), sigma_xy_px, config.default_sigma_xy * diameter_px),
                             floor)
    sigma_d_px = np.maximum(np.where(np.isfinite(sigma_d_px), sigma_d_px, config.default_sigma_diameter * diameter_px),
                            floor)
    col, row = fused["image_col_px"].to_numpy(float), fused["image_row_px"].to_numpy(float)
    x_m, y_m = grid.to_map(col, row)
    res = grid.resolution_m
    out = pd.DataFrame({
        "image_col_px": col, "image_row_px": row, "image_diameter_px": diameter_px, "x_m": x_m, "y_m": y_m,
        "diameter_m": diameter_px * res, "depth_m": depth_px * res, "sigma_xy_m": sigma_xy_px * res,
        "sigma_diameter_m": sigma_d_px * res, "sigma_depth_m": sigma_depth_px * res,
        "confidence": fused["confidence"].to_numpy(float), "detector": fused["detector"].astype(object).to_numpy(),
        "geometry_source": fused["geometry_source"].astype(object).to_numpy(),
    })
    if with_lonlat:
        out["lon_deg"], out["lat_deg"] = grid.to_lonlat(col, row)
    return out.sort_values("confidence", ascending=False, kind="stable").reset_index(drop=True)
