"""Interop exports of a crater table: Robbins-2018-style CSV and craterstats ``.scc`` spatial counts.

Both take a catalog DataFrame (``catalog.db.read_catalog``: metres in the site CRS, degrees lon/lat).
"""
from __future__ import annotations

import datetime as dt
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from pyproj import CRS

from catalog.atomic import atomic_path, write_text_atomic
from catalog.crs import MOON_RADIUS_M, map_to_lonlat
from catalog.db.boxes import box_outline
from onboard.tiles import check_bbox

SCC_EDGE_POINTS = 16  # vertices per side of the exported area polygon


def robbins_frame(craters: pd.DataFrame) -> pd.DataFrame:
    """Crater table in the column conventions of the Robbins (2018) lunar crater database.

    Latitude planetocentric degrees, longitude degrees east in [0, 360), diameters and depths in km;
    LunarNav extras (confidence, detector, source, site x/y in m) follow the Robbins columns.
    """
    return pd.DataFrame({
        "CRATER_ID": craters["crater_id"].astype(str),
        "LAT_CIRC_IMG": craters["lat_deg"],
        "LON_CIRC_IMG": np.mod(craters["lon_deg"], 360.0),
        "DIAM_CIRC_IMG": craters["diameter_m"].astype(float) / 1000.0,
        "DIAM_CIRC_SD_IMG": craters["sigma_diameter_m"].astype(float) / 1000.0,
        "DEPTH_RIMFLOOR_TOPOG": craters["depth_m"].astype(float) / 1000.0,
        "CONFIDENCE": craters["confidence"],
        "DETECTOR": craters["detector"],
        "SOURCE": craters["source"],
        "X_SITE_M": craters["x_m"],
        "Y_SITE_M": craters["y_m"],
    })


def write_robbins_csv(craters: pd.DataFrame, path: str | Path) -> Path:
    """Write :func:`robbins_frame` of ``craters`` as CSV (atomically); returns the path."""
    path = Path(path)
    with atomic_path(path) as tmp:
        robbins_frame(craters).to_csv(tmp, index=False, float_format="%.7f")
    return path


def scc_text(craters: pd.DataFrame, site_crs: CRS, bbox: Sequence[float], name: str = "LunarNav area") -> str:
    """craterstats spatial crater count (``.scc``) of the craters centred in ``bbox`` (metres, site CRS).

    The area is the box itself (its size in km^2 from the site's Transverse Mercator metres, whose scale
    error is negligible over a site); diameters are written in km with fraction 1.
    """
    box = check_bbox(bbox)
    inside = craters[craters.x_m.between(box[0], box[2]) & craters.y_m.between(box[1], box[3])]
    xs, ys = box_outline(box, SCC_EDGE_POINTS)
    lon, lat = map_to_lonlat(site_crs, xs, ys)
    area_km2 = (box[2] - box[0]) * (box[3] - box[1]) / 1e6
    perimeter_km = 2.0 * ((box[2] - box[0]) + (box[3] - box[1])) / 1000.0
    radius_km = MOON_RADIUS_M / 1000.0
    lines = [
        "# Spatial crater count",
        "#",
        f"# Date of measurement = {dt.date.today():%d/%m/%Y}",
        "# Written by LunarNav catalog.db.exports",
        "#",
        "# Ellipsoid axes:",
        *(f"{axis}-axis radius = {radius_km} <km>" for axis in "abc"),
        "coordinate_system_name = Moon_2015_Sphere_Ocentric",
        "#",
        "# area_shapes:",
        "unit_boundary = {vertex, sub_area, tag, lon, lat",
        *(f"{i + 1}\t1\text\t{lo:.10f}\t{la:.10f}" for i, (lo, la) in enumerate(zip(lon, lat))),
        "}",
        "#",
        f"# Area_name 1 = {name}",
        f"# Area_size 1 = {area_km2:.10f} <km^2>",
        "#",
        f"Total_area = {area_km2:.10f} <km^2>",
        f"Perimeter = {perimeter_km:.6f}",  # craterstats 3.2 parses this value without a unit
        "#",
        "# crater_diameters:",
        "crater = {diam, fraction, lon, lat, topo_scale_factor",
        *(f"{d / 1000.0:.10f}\t1\t{lo:.10f}\t{la:.10f}\t1"
          for d, lo, la in zip(inside.diameter_m, inside.lon_deg, inside.lat_deg)),
        "}",
        "",
    ]
    return "\n".join(lines)


def write_scc(craters: pd.DataFrame, site_crs: CRS, bbox: Sequence[float], path: str | Path,
              name: str = "LunarNav area") -> Path:
    """Write :func:`scc_text` to ``path`` atomically; returns the path."""
    path = Path(path)
    write_text_atomic(path, scc_text(craters, site_crs, bbox, name))
    return path


def read_scc(path: str | Path) -> tuple[float, np.ndarray]:
    """Total area (km^2) and crater diameters (km) of a craterstats ``.scc`` file.

    A minimal reader for reference curves: craterstats 3.2 itself rejects the ``Perimeter = x <km>``
    lines of its own sample files. ``ValueError`` naming the file when either part is absent.
    """
    text = Path(path).read_text(encoding="utf-8-sig")
    area = re.search(r"^Total_area\s*=\s*([0-9.eE+-]+)", text, re.MULTILINE)
    block = re.search(r"^crater\s*=\s*\{([^\n]*)\n(.*?)^\}", text, re.MULTILINE | re.DOTALL)
    if area is None or block is None:
        raise ValueError(f"{path}: not a craterstats spatial crater count (no Total_area or crater block)")
    names = [n.strip() for n in block.group(1).split(",")]
    rows = [line.split() for line in block.group(2).splitlines() if line.strip() and not line.startswith("#")]
    diam = np.array([float(r[names.index("diam")]) for r in rows])
    return float(area.group(1)), diam
