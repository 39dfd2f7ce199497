"""Atomic writers and readers for the simulator's files (GeoTIFF, PNG, Parquet, JSON)."""
from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pandas as pd
import rasterio
from affine import Affine
from pyproj import CRS

from catalog.atomic import atomic_path, write_text_atomic


def write_geotiff(path: str | Path, array: np.ndarray, transform: Affine, crs: CRS,
                  tags: dict | None = None, nodata: float | None = None) -> None:
    """Single-band tiled, deflate-compressed GeoTIFF (row 0 = north), written atomically."""
    array = np.asarray(array)
    profile = {"driver": "GTiff", "height": array.shape[0], "width": array.shape[1], "count": 1,
               "dtype": array.dtype.name, "crs": crs.to_wkt(), "transform": transform, "compress": "deflate",
               "tiled": True, "blockxsize": 256, "blockysize": 256,
               "predictor": 3 if array.dtype.kind == "f" else 2}
    if nodata is not None:
        profile["nodata"] = nodata
    with atomic_path(path) as tmp:
        with rasterio.open(tmp, "w", **profile) as dst:
            dst.write(array, 1)
            if tags:
                dst.update_tags(**{k: str(v) for k, v in tags.items()})


def read_geotiff(path: str | Path) -> tuple[np.ndarray, Affine, CRS, dict]:
    """(band 1, transform, CRS, tags) of a GeoTIFF."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such raster")
    with rasterio.open(path) as src:
        return src.read(1), src.transform, CRS.from_user_input(src.crs), src.tags()


def write_png(path: str | Path, image: np.ndarray) -> None:
    """8- or 16-bit greyscale PNG, written atomically."""
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), image):
            raise ValueError(f"{path}: could not encode PNG")


def write_json(path: str | Path, obj: dict) -> None:
    """Indented UTF-8 JSON, written atomically."""
    write_text_atomic(path, json.dumps(obj, indent=2) + "\n")


def write_parquet(path: str | Path, frame: pd.DataFrame) -> None:
    """Parquet (pyarrow), written atomically."""
    with atomic_path(path) as tmp:
        frame.to_parquet(tmp, index=False)


def write_npz(path: str | Path, **arrays: np.ndarray) -> None:
    """Compressed .npz, written atomically."""
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
