"""``python -m catalog ortho``: build the ortho-mosaic, refined DEM and cameras of a descent."""
from __future__ import annotations

import argparse
from pathlib import Path

from catalog.ortho.config import OrthoConfig
from catalog.ortho.pipeline import build_ortho


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``ortho`` sub-command."""
    p = subparsers.add_parser("ortho", help="register descent frames to the orbital map; build ortho + DEM",
                              description=__doc__.splitlines()[0])
    p.add_argument("--frames", required=True, type=Path, help="descent directory (frame_*.png, cameras.json)")
    p.add_argument("--orbital", required=True, type=Path, help="orbital ortho-image GeoTIFF (lunar CRS)")
    p.add_argument("--dtm", required=True, type=Path, help="orbital DTM GeoTIFF (same CRS)")
    p.add_argument("--out", required=True, type=Path, help="output directory")
    p.add_argument("--seed", type=int, default=0, help="seed of every randomised step (default 0)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run the pipeline; returns 0, or 1 when the reconstruction is partial."""
    report = build_ortho(args.frames, args.orbital, args.dtm, args.out, OrthoConfig(seed=args.seed))
    print(f"registered {report['n_registered']}/{report['n_frames']} frames"
          + (" (PARTIAL)" if report["partial"] else "")
          + f"; control RMS {report['control_rms_m']:.2f} m; outputs in {args.out}")
    return 1 if report["partial"] else 0
