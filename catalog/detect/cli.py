"""``python -m catalog detect``: detect craters on an image and/or a DEM, write a Parquet table."""
from __future__ import annotations

import argparse
import logging
import time

import pyarrow as pa
import pyarrow.parquet as pq

from catalog.atomic import atomic_path
from catalog.detect.label_styles import LABEL_STYLES
from catalog.detect.pipeline import METHODS, DetectConfig, detect_craters
from catalog.detect.raster_io import Raster, read_raster, resample_to

LOG = logging.getLogger(__name__)


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``detect`` sub-command to the ``python -m catalog`` parser."""
    p = subparsers.add_parser("detect", help="detect craters on an orbital image and/or DEM",
                              description=__doc__)
    p.add_argument("--image", help="orbital image: GeoTIFF (georeferenced) or PNG/JPEG (needs --resolution)")
    p.add_argument("--dem", help="DEM in metres: GeoTIFF or PDS .LBL (e.g. LOLA LDEM_4.LBL)")
    p.add_argument("--resolution", type=float, metavar="M_PER_PX",
                   help="metres per pixel (required for PNG/JPEG; checked against a GeoTIFF's transform)")
    p.add_argument("--sun-azimuth", type=float, metavar="DEG",
                   help="sun azimuth, degrees clockwise from north towards the sun (default: tags or estimated)")
    p.add_argument("--sun-incidence", type=float, metavar="DEG",
                   help="sun incidence from the zenith, degrees (default: tags or estimated)")
    p.add_argument("--method", choices=METHODS, default="fused", help="detectors to run (default: fused)")
    p.add_argument("--label-style", choices=LABEL_STYLES, default=LABEL_STYLES[0],
                   help="which craters the CNN reports: 'nac' (default) those human NAC labellers count, 'visible' "
                        "also the faint ones with apparent depth/D >= 0.05 (the synthetic sites' truth rule)")
    p.add_argument("--out", required=True, metavar="OUT.parquet", help="output Parquet table")
    p.set_defaults(func=run)


def _check_args(args: argparse.Namespace) -> None:
    if not args.image and not args.dem:
        raise ValueError("--image: give --image, --dem or both")
    if args.resolution is not None and not (args.resolution > 0 and args.resolution < 1e6):
        raise ValueError(f"--resolution: expected a positive number of metres per pixel, got {args.resolution}")
    if args.sun_azimuth is not None and not -360.0 <= args.sun_azimuth <= 360.0:
        raise ValueError(f"--sun-azimuth: expected degrees in [-360, 360], got {args.sun_azimuth}")
    if args.sun_incidence is not None and not 0.0 < args.sun_incidence < 90.0:
        raise ValueError(f"--sun-incidence: expected degrees in (0, 90), got {args.sun_incidence}")
    if not str(args.out).endswith(".parquet"):
        raise ValueError(f"--out: expected a .parquet path, got {args.out}")


def run(args: argparse.Namespace) -> int:
    """Run the detection described by ``args``; returns the exit code (0)."""
    _check_args(args)
    image = read_raster(args.image) if args.image else None
    dem = read_raster(args.dem) if args.dem else None
    reference: Raster = image if image is not None else dem
    if image is not None and dem is not None:
        dem = resample_to(dem, image)
    if not reference.georeferenced and args.resolution is None:
        raise ValueError(f"--resolution: required for {reference.source}, which has no georeferencing")
    azimuth = args.sun_azimuth if args.sun_azimuth is not None else (image.sun_azimuth_deg if image else None)
    incidence = args.sun_incidence if args.sun_incidence is not None else (image.sun_incidence_deg if image else None)
    start = time.perf_counter()
    try:
        table = detect_craters(
            image=image.data if image is not None else None, dem=dem.data if dem is not None else None,
            resolution_m=args.resolution, sun_azimuth_deg=azimuth, sun_incidence_deg=incidence, method=args.method,
            transform=reference.transform, crs=reference.crs, config=DetectConfig(cnn_label_style=args.label_style))
    except ValueError as exc:       # the detector names the array ("image: ..."); the user needs the file too
        raise ValueError(f"{', '.join(str(p) for p in (args.image, args.dem) if p)}: {exc}") from exc
    with atomic_path(args.out) as tmp:
        pq.write_table(pa.Table.from_pandas(table, preserve_index=False), tmp)
    LOG.info("%d craters in %.1f s -> %s", len(table), time.perf_counter() - start, args.out)
    return 0
