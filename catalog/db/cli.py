"""``python -m catalog export {robbins,scc} CATALOG_DIR OUT [--bbox XMIN YMIN XMAX YMAX]``.

robbins: Robbins-2018-style CSV of the catalog (or of the craters in the box).
scc: craterstats spatial crater count of the box (required), for SFD plots with ``craterstats``.
"""
from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

from pyproj import CRS

from catalog.db.exports import write_robbins_csv, write_scc
from catalog.db.reader import read_catalog
from onboard.tile_schema import MANIFEST_NAME

log = logging.getLogger(__name__)


def _site_crs(catalog_dir: Path) -> CRS:
    return CRS.from_json_dict(json.loads((catalog_dir / MANIFEST_NAME).read_text(encoding="utf-8"))["crs"])


def run_export(args: argparse.Namespace) -> int:
    """Run one export; returns the exit code."""
    catalog_dir = Path(args.catalog_dir)
    craters = read_catalog(catalog_dir, bbox=args.bbox)
    if args.format == "robbins":
        write_robbins_csv(craters, args.out)
    else:
        if args.bbox is None:
            raise ValueError("--bbox: required for the scc export (the counted area)")
        write_scc(craters, _site_crs(catalog_dir), args.bbox, args.out, name=args.name)
    log.info("wrote %d craters to %s", len(craters), args.out)
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``export`` sub-command."""
    parser = subparsers.add_parser("export", help="export a crater catalog (Robbins CSV, craterstats .scc)",
                                   description=__doc__)
    parser.add_argument("format", choices=["robbins", "scc"])
    parser.add_argument("catalog_dir", help="catalog directory holding manifest.json")
    parser.add_argument("out", help="output file (.csv or .scc)")
    parser.add_argument("--bbox", type=float, nargs=4, metavar=("XMIN", "YMIN", "XMAX", "YMAX"),
                        help="area in metres of the site CRS (required for scc)")
    parser.add_argument("--name", default="LunarNav area", help="area name written in the .scc header")
    parser.set_defaults(func=run_export)
