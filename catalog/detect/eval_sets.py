"""Evaluation scenes for the detector: held-out sim sites, NAC validation tiles, LOLA vs Head 2010,
and the independent metre-scale terrain generator.

A :class:`Scene` carries the detector inputs and the truth in the input's pixel frame (integer =
pixel centre). Seeds here are disjoint from every seed used for tuning or training (sim: 9000+,
eval_terrain: 1000+; tuning used 0-9).
"""
from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

from catalog.crs import MOON_RADIUS_M
from catalog.detect.eval_terrain import EvalTerrainConfig, make_eval_terrain
from catalog.detect.raster_io import read_raster

SIM_SEED0 = 9000
EVAL_TERRAIN_SEED0 = 1000
#: NAC tiles held out when the CNN's config names none (the CNN engineer's fixed split)
DEFAULT_NAC_VAL_TILES = ("M1229577647_mosaic_train_small", "M180000082_mosaic_train_small")


@dataclass
class Scene:
    """One evaluation input and its truth.

    truth: (m, 3) col, row, diameter px; truth_depth_px: (m,) or None; truth_keep: (m,) bool subset
    scored for recall; min_det_px: detections at least this large are scored for precision;
    det_region: optional predicate (k, 3) -> bool for detections that lie in the scored area;
    metric: optional map of (k, 3) pixel circles to ground-pixel circles for matching, e.g. (k, 4) with
        3-D centres on the sphere for a global equirectangular grid.
    extra_truth_keep: further named truth subsets scored alongside ``truth_keep`` (e.g. sim "all").
    protocols: stricter scoring protocols (``catalog.detect.scoring.PROTOCOLS``) reported beside the default, for
        scenes whose truth below the size cut is missing rather than known (the NAC labels).
    """

    name: str
    resolution_m: float
    truth: np.ndarray
    truth_keep: np.ndarray
    min_det_px: float
    image: np.ndarray | None = None
    dem: np.ndarray | None = None
    sun_azimuth_deg: float | None = None
    sun_incidence_deg: float | None = None
    transform: object = None
    crs: object = None
    truth_depth_px: np.ndarray | None = None
    det_region: Callable[[np.ndarray], np.ndarray] | None = None
    metric: Callable[[np.ndarray], np.ndarray] | None = None
    extra_truth_keep: dict[str, np.ndarray] = field(default_factory=dict)
    protocols: tuple[str, ...] = ()
    info: dict = field(default_factory=dict)


def sim_scenes(n: int, size_m: float = 500.0, res_m: float = 0.5, dtm_res_m: float = 1.0,
               with_dtm: bool = False, seed0: int = SIM_SEED0,
               criteria: VisibleTruth | None = None) -> Iterator[Scene]:
    """Held-out sim sites (seeds ``seed0``.. ``seed0 + n - 1``, default 9000+): NAC-like image, optional coarser
    noisy DTM resampled to its grid. Scored on the visible truth (``criteria``, default :class:`VisibleTruth`);
    ``extra_truth_keep["all"]`` is every crater above the size cut."""
    from sim.orbital import orbital_dtm, orbital_image  # sim is used only to make evaluation inputs
    from sim.terrain import TerrainConfig, make_terrain
    criteria = criteria if criteria is not None else VisibleTruth()
    for seed in range(seed0, seed0 + n):
        rng = np.random.default_rng(seed)
        azimuth, incidence = float(rng.uniform(0.0, 360.0)), float(rng.uniform(55.0, 82.0))
        terrain = make_terrain(TerrainConfig(size_m=size_m, res_m=res_m), seed=seed)
        image, _ = orbital_image(terrain, res_m, azimuth, incidence, seed=seed)
        dem = None
        if with_dtm:
            coarse, _ = orbital_dtm(terrain, res_m=dtm_res_m, seed=seed)
            dem = cv2.resize(coarse, image.shape[::-1], interpolation=cv2.INTER_LINEAR)
        truth, depth_px, visible = sim_truth(terrain.craters, terrain.x_west_m, terrain.y_north_m, res_m, criteria)
        large = truth[:, 2] >= criteria.min_diameter_px
        yield Scene(name=f"sim-{seed}", resolution_m=res_m, truth=truth, truth_keep=visible, min_det_px=10.0,
                    image=image, dem=dem, sun_azimuth_deg=azimuth, sun_incidence_deg=incidence,
                    truth_depth_px=depth_px, extra_truth_keep={"all": large},
                    info={"sun_azimuth_deg": azimuth, "sun_incidence_deg": incidence})


@dataclass(frozen=True)
class VisibleTruth:
    """Which sim truth craters a detector is scored on: the issue's rule for the independent DEMs, applied to
    the sim truth's apparent state (``sim.terrain.APPARENT_COLUMNS``).

    min_diameter_px: size cut (10). min_apparent_depth_ratio: apparent rim-to-floor depth / D (0.05).
    drop_obliterated: drop craters whose rim or centre a younger crater destroyed (True).
    """

    min_diameter_px: float = 10.0
    min_apparent_depth_ratio: float = 0.05
    drop_obliterated: bool = True


def sim_truth(craters: pd.DataFrame, x_west_m: float, y_north_m: float, res_m: float,
              criteria: VisibleTruth = VisibleTruth()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sim truth circles (m, 3: col, row, formed crest diameter px), their apparent rim-to-floor depths (px: on
    the final height field, after later craters and degradation; the formed depth where the apparent one is NaN),
    which is what any measurement can see, and the visible-truth mask (apparent depth / formed diameter).

    The formed diameter is the rendered crest: the profile keeps the crest at rho = 1 (isolated craters
    measure within 1 %); ``apparent_diameter_m`` adds the shift of the azimuthal-mean crest on the rough,
    overprinted site (median +1.5 % for young craters), which is mostly the noise bias of picking the top of an
    asymmetric, rounded crest."""
    diameter = craters["diameter_m"].to_numpy(float)
    depth = apparent_depth_m(craters)
    truth = np.column_stack([(craters["x_m"].to_numpy(float) - x_west_m) / res_m - 0.5,
                             (y_north_m - craters["y_m"].to_numpy(float)) / res_m - 0.5, diameter / res_m])
    visible = (truth[:, 2] >= criteria.min_diameter_px) & apparent_visible(craters, criteria)
    return truth, depth / res_m, visible


def apparent_depth_m(craters: pd.DataFrame) -> np.ndarray:
    """Apparent rim-to-floor depth (m) of each sim truth crater, the formed depth where it is NaN."""
    depth = craters["apparent_depth_m"].to_numpy(float)
    return np.where(np.isfinite(depth), depth, craters["depth_m"].to_numpy(float))


def apparent_visible(craters: pd.DataFrame, criteria: VisibleTruth = VisibleTruth()) -> np.ndarray:
    """Bool mask of the sim truth craters that ``criteria`` keeps before its size cut: apparent depth / formed
    diameter at least ``min_apparent_depth_ratio`` and, with ``drop_obliterated``, not obliterated."""
    visible = apparent_depth_m(craters) / craters["diameter_m"].to_numpy(float) >= criteria.min_apparent_depth_ratio
    if criteria.drop_obliterated:
        visible &= ~craters["obliterated"].to_numpy(bool)
    return visible


def nac_val_tiles(repo_root: Path) -> list[str]:
    """NAC validation tile names: ``val_tiles`` of models/crater_cnn/config.json, else the fixed split."""
    config = repo_root / "models" / "crater_cnn" / "config.json"
    if config.is_file():
        tiles = json.loads(config.read_text()).get("val_tiles")
        if tiles:
            return list(tiles)
    return list(DEFAULT_NAC_VAL_TILES)


def _read_nac_labels(path: Path) -> np.ndarray:
    """NAC label circles (k, 3); the label format is owned by the CNN's NAC reader."""
    from catalog.detect.cnn.nac import read_nac_labels
    return read_nac_labels(path).astype(float)


def nac_scenes(nac_dir: Path, tiles: list[str]) -> Iterator[Scene]:
    """Real NAC validation tiles at 0.5 m/px; sun unknown (estimated by the detector); craters >= 8 px (the
    labels stop there, so the stricter protocols are scored too)."""
    for name in tiles:
        image = cv2.imread(str(nac_dir / f"{name}.png"), cv2.IMREAD_UNCHANGED)
        if image is None:
            raise FileNotFoundError(f"{nac_dir / name}.png: NAC tile not found")
        truth = _read_nac_labels(nac_dir / f"{name}.txt")
        yield Scene(name=name, resolution_m=0.5, truth=truth, truth_keep=truth[:, 2] >= 8.0, min_det_px=8.0,
                    image=image, protocols=("size_cut_both", "every_detection"))


def lola_scene(lola_dir: Path, lon_range: tuple[float, float] = (0.0, 180.0), min_px: float = 8.0,
               max_abs_lat: float = 60.0) -> Scene:
    """LOLA LDEM_4 vs Head et al. 2010 in ``lon_range`` (E; the catalog covers 0-180), |lat| <= 60,
    D >= 8 px; matching on the sphere in ground pixels."""
    raster = read_raster(lola_dir / "LDEM_4.LBL")
    head = pd.read_csv(lola_dir / "head2010_craters_east.csv")
    rows, cols = raster.data.shape
    px_per_deg = cols / 360.0
    pixel_m = abs(raster.transform.e)
    truth = np.column_stack([head["lon_deg"].to_numpy() * px_per_deg - 0.5,
                             (90.0 - head["lat_deg"].to_numpy()) * px_per_deg - 0.5,
                             head["diameter_km"].to_numpy() * 1000.0 / pixel_m])

    def in_region(circles: np.ndarray) -> np.ndarray:
        lon = (circles[:, 0] + 0.5) / px_per_deg
        lat = 90.0 - (circles[:, 1] + 0.5) / px_per_deg
        return (lon >= lon_range[0]) & (lon < lon_range[1]) & (np.abs(lat) <= max_abs_lat)

    def metric(circles: np.ndarray) -> np.ndarray:
        """3-D centres on the sphere in ground pixels (chord ~ arc at matching distances), diameter."""
        lon = np.radians((circles[:, 0] + 0.5) / px_per_deg)
        lat = np.radians(90.0 - (circles[:, 1] + 0.5) / px_per_deg)
        radius_px = MOON_RADIUS_M / pixel_m
        return np.column_stack([radius_px * np.cos(lat) * np.cos(lon), radius_px * np.cos(lat) * np.sin(lon),
                                radius_px * np.sin(lat), circles[:, 2]])

    keep = in_region(truth) & (truth[:, 2] >= min_px)
    return Scene(name=f"lola-ldem4-head2010-{lon_range[0]:.0f}-{lon_range[1]:.0f}E", resolution_m=pixel_m,
                 truth=truth, truth_keep=keep, min_det_px=min_px,
                 dem=raster.data, transform=raster.transform, crs=raster.crs, det_region=in_region, metric=metric)


def eval_terrain_scenes(n: int, config: EvalTerrainConfig = EvalTerrainConfig()) -> Iterator[Scene]:
    """Independent metre-scale DEM tiles (seeds 1000+): craters >= 10 px with depth/D >= 0.05."""
    for seed in range(EVAL_TERRAIN_SEED0, EVAL_TERRAIN_SEED0 + n):
        tile = make_eval_terrain(config, seed=seed)
        c = tile.craters
        truth = c[["col_px", "row_px", "diameter_px"]].to_numpy(float)
        keep = (truth[:, 2] >= 10.0) & (c["depth_ratio"].to_numpy() >= 0.05)
        yield Scene(name=f"eval-terrain-{seed}", resolution_m=tile.res_m, truth=truth, truth_keep=keep,
                    min_det_px=10.0, dem=tile.height, truth_depth_px=c["depth_m"].to_numpy() / tile.res_m)
