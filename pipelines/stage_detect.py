"""Tiled crater detection over a large raster, scaled out with Dask.

The raster is cut into square core tiles with an overlap halo; :func:`detect_tile` is a pure function
(one tile in, one Parquet part out) that runs the detector on core + halo and keeps the craters
centred in the core, so every crater is reported by exactly one tile and the result does not depend
on how many workers ran the tiles. Residual duplicates across borders are fused by the merge stage.
"""
from __future__ import annotations

import contextlib
import importlib
import logging
import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import rasterio
from rasterio.enums import Resampling
from rasterio.windows import Window, from_bounds
from rasterio.windows import bounds as window_bounds
from rasterio.windows import transform as window_transform
from tqdm import tqdm

from catalog.atomic import atomic_path
from catalog.detect.pipeline import DetectConfig as CraterDetectConfig
from pipelines.stage_config import DaskConfig, DetectConfig

log = logging.getLogger(__name__)

DEFAULT_DETECTOR = "catalog.detect:detect_craters"
#: detection columns carried into the merge stage (others, e.g. pixel coordinates, are dropped)
KEPT_COLUMNS = ("x_m", "y_m", "diameter_m", "depth_m", "sigma_xy_m", "sigma_diameter_m", "sigma_depth_m",
                "confidence", "detector")


@dataclass(frozen=True)
class RasterTile:
    """A core window of the raster (pixels, row 0 = north) plus its halo, clipped to the raster."""

    row0: int
    col0: int
    rows: int
    cols: int
    halo: int

    @property
    def tile_id(self) -> str:
        """Stable id from the tile's top-left pixel (row, column) in the source raster."""
        return f"r{self.row0:06d}_c{self.col0:06d}"

    def read_window(self, height: int, width: int) -> Window:
        """Core + halo window, clipped to a raster of ``height`` x ``width`` pixels."""
        r0, c0 = max(self.row0 - self.halo, 0), max(self.col0 - self.halo, 0)
        r1 = min(self.row0 + self.rows + self.halo, height)
        c1 = min(self.col0 + self.cols + self.halo, width)
        return Window(c0, r0, c1 - c0, r1 - r0)


def tile_grid(height: int, width: int, tile_px: int, halo_px: int) -> list[RasterTile]:
    """Core tiles covering a ``height`` x ``width`` raster, row-major from the north-west corner."""
    return [RasterTile(r, c, min(tile_px, height - r), min(tile_px, width - c), halo_px)
            for r in range(0, height, tile_px) for c in range(0, width, tile_px)]


@dataclass(frozen=True)
class DetectJob:
    """Everything a tile task needs (picklable): input rasters, illumination, detector and output folder.

    detector: a ``"module:function"`` path (resolved on the worker) or a callable with the signature of
    ``catalog.detect.detect_craters``; source: image id written into the ``source`` column.
    """

    image_path: str
    dem_path: str | None
    sun_azimuth_deg: float | None
    sun_incidence_deg: float | None
    config: DetectConfig
    source: str
    parts_dir: str
    detector: str | Callable[..., pd.DataFrame] = DEFAULT_DETECTOR


def detector_name(detector: str | Callable[..., pd.DataFrame]) -> str:
    """The ``"module:function"`` path of a detector (part of the detection stages' keys)."""
    return detector if isinstance(detector, str) else f"{detector.__module__}:{detector.__qualname__}"


def resolve_detector(detector: str | Callable[..., pd.DataFrame]) -> Callable[..., pd.DataFrame]:
    """The detector function of a ``"module:function"`` path (or the callable itself)."""
    if callable(detector):
        return detector
    module, _, name = detector.partition(":")
    return getattr(importlib.import_module(module), name)


def read_dem_window(dem_path: str, bounds: tuple[float, float, float, float], shape: tuple[int, int]) -> np.ndarray:
    """DEM heights over map ``bounds`` resampled (bilinear) onto an image window of ``shape``."""
    with rasterio.open(dem_path) as dem:
        window = from_bounds(*bounds, transform=dem.transform)
        return dem.read(1, window=window, out_shape=shape, resampling=Resampling.bilinear, boundless=True,
                        fill_value=np.nan, masked=False).astype(np.float32)


def empty_detections() -> pd.DataFrame:
    """A detection table with no rows (the columns later stages rely on)."""
    return pd.DataFrame({c: pd.Series(dtype=float) for c in ("x_m", "y_m", "diameter_m")})


def _fill_nodata(image: np.ndarray, dem: np.ndarray | None) -> tuple[np.ndarray | None, np.ndarray | None]:
    """NaN (uncovered) image pixels set to the median of the valid ones; None for an image or DEM with
    no valid pixel (a tile outside a mosaic's coverage)."""
    if dem is not None and not np.isfinite(dem).any():
        dem = None
    if image.dtype.kind == "f":
        valid = np.isfinite(image)
        if not valid.any():
            return None, dem
        if not valid.all():
            image = np.where(valid, image, np.median(image[valid])).astype(image.dtype)
    return image, dem


def detect_tile(job: DetectJob, tile: RasterTile) -> str:
    """Detect craters in one tile (core + halo); write those centred in the core to a Parquet part.

    Returns the part's path. Pure: the output depends only on ``job`` and ``tile``.
    """
    with rasterio.open(job.image_path) as src:
        window = tile.read_window(src.height, src.width)
        image = src.read(1, window=window)
        transform = window_transform(window, src.transform)
        full_transform, crs, res = src.transform, src.crs, float(src.res[0])
    bounds = window_bounds(window, full_transform)
    dem = read_dem_window(job.dem_path, bounds, image.shape) if job.dem_path else None
    image, dem = _fill_nodata(image, dem)
    if image is None:
        found = empty_detections()
    else:
        found = resolve_detector(job.detector)(image, dem, res, sun_azimuth_deg=job.sun_azimuth_deg,
                                                sun_incidence_deg=job.sun_incidence_deg, method=job.config.method,
                                                transform=transform, crs=crs,
                                                config=CraterDetectConfig(cnn_label_style=job.config.label_style))
    cols, rows = ~full_transform @ (found["x_m"].to_numpy(float), found["y_m"].to_numpy(float))
    core = ((rows >= tile.row0) & (rows < tile.row0 + tile.rows) & (cols >= tile.col0)
            & (cols < tile.col0 + tile.cols))
    if "confidence" in found:
        core &= found["confidence"].to_numpy(float) >= job.config.min_confidence
    part = found.loc[core, [c for c in KEPT_COLUMNS if c in found]].reset_index(drop=True)
    part["source"] = job.source
    part["raster_tile"] = tile.tile_id
    out = Path(job.parts_dir) / f"{tile.tile_id}.parquet"
    with atomic_path(out) as tmp:
        part.to_parquet(tmp, index=False)
    return str(out)


def detect_raster(job: DetectJob, client=None) -> pd.DataFrame:
    """Run :func:`detect_tile` over every tile of ``job.image_path``; on ``client`` (dask.distributed)
    when given, else serially. Returns all detections sorted by tile then position (deterministic)."""
    with rasterio.open(job.image_path) as src:
        tiles = tile_grid(src.height, src.width, job.config.tile_px, job.config.halo_px)
    Path(job.parts_dir).mkdir(parents=True, exist_ok=True)
    label = f"detect {Path(job.image_path).name}"
    if client is None:
        paths = [detect_tile(job, t) for t in tqdm(tiles, desc=label, unit="tile")]
    else:
        from distributed import as_completed

        futures = client.map(detect_tile, [job] * len(tiles), tiles, pure=False)
        for _ in tqdm(as_completed(futures), total=len(futures), desc=label, unit="tile"):
            pass
        paths = client.gather(futures)
    frames = [pd.read_parquet(p) for p in paths]
    frames = [f for f in frames if len(f)]
    if not frames:
        return empty_detections()
    detections = pd.concat(frames, ignore_index=True)
    return detections.sort_values(["raster_tile", "y_m", "x_m"], kind="stable").reset_index(drop=True)


#: malloc settings of local Dask workers. Dask's default (``MALLOC_TRIM_THRESHOLD_=65536``, meant to hand freed memory
#: back to the OS) also pins glibc's mmap threshold at 128 KiB, so every array the detectors allocate is a fresh
#: mmap whose pages the kernel zeroes again (a 640 px tile: 520k page faults, 0.85 s user + 1.13 s system time in a
#: worker, against 0.80 + 0.02 s in-process). These keep blocks up to 32 MiB on the heap and trim above 256 MiB.
WORKER_MALLOC_ENV = {"MALLOC_MMAP_THRESHOLD_": 1 << 25, "MALLOC_TRIM_THRESHOLD_": 1 << 28}


def local_cluster(n_workers: int, threads_per_worker: int = 1):
    """A ``distributed.LocalCluster`` of ``n_workers`` processes started with :data:`WORKER_MALLOC_ENV`
    (and Dask's other worker settings, e.g. one OpenMP thread); no dashboard."""
    import dask
    from distributed import LocalCluster

    environ = {**dask.config.get("distributed.nanny.pre-spawn-environ", {}), **WORKER_MALLOC_ENV}
    with dask.config.set({"distributed.nanny.pre-spawn-environ": environ}):
        return LocalCluster(n_workers=n_workers, threads_per_worker=threads_per_worker, dashboard_address=":0")


class LazyCluster:
    """A dask.distributed client created on first use (so up-to-date builds start no cluster).

    Uses ``config.scheduler``, else ``$DASK_SCHEDULER_ADDRESS``, else a local cluster of
    ``config.n_workers`` processes (0 = one per CPU core; 1 = no cluster, tiles run serially in this
    process and ``client`` is None). A ``client`` passed in is borrowed: used as is, never closed here.
    """

    def __init__(self, config: DaskConfig, client=None):
        self.config = config
        self._client = client
        self._owned = client is None
        self._cluster = None

    @property
    def client(self):
        """The Dask client, starting a local cluster (or connecting to the configured scheduler) on first use."""
        if self._client is None:
            from distributed import Client

            address = self.config.scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS")
            if address:
                log.info("using the Dask scheduler at %s", address)
                self._client = Client(address)
            elif self.config.n_workers == 1:
                return None
            else:
                n = self.config.n_workers or os.cpu_count() or 1
                log.info("starting a local Dask cluster of %d workers", n)
                self._cluster = local_cluster(n, self.config.threads_per_worker)
                self._client = Client(self._cluster)
        return self._client

    def close(self) -> None:
        """Close the client and the local cluster if this object started them."""
        if self._client is not None and self._owned:
            self._client.close()
        if self._cluster is not None:
            self._cluster.close()
        self._client = self._cluster = None


@contextlib.contextmanager
def lazy_cluster(config: DaskConfig, client=None) -> Iterator[LazyCluster]:
    """Context manager around :class:`LazyCluster` that always closes it."""
    cluster = LazyCluster(config, client)
    try:
        yield cluster
    finally:
        cluster.close()
