"""``python -m sim <command>``: synthetic sites, rover traverses and the seed paper's datasets."""
from __future__ import annotations

import argparse
import dataclasses
import sys

from catalog.cli_runner import run_parsed
from sim.descent import DescentConfig
from sim.site import SiteConfig, make_site
from sim.traverse import SENSORS, TraverseConfig, write_traverse


def _site(args: argparse.Namespace) -> int:
    defaults = SiteConfig()
    config = SiteConfig(lon0_deg=args.lon, lat0_deg=args.lat, size_m=args.size_m, res_m=args.res_m,
                        sun_azimuth_deg=args.sun_az, sun_incidence_deg=args.sun_inc, seed=args.seed,
                        descent=dataclasses.replace(defaults.descent, n_frames=args.frames))
    make_site(args.out, config)
    return 0


def _traverse(args: argparse.Namespace) -> int:
    sensors = tuple(s for s in args.sensors.split(",") if s)
    config = TraverseConfig(steps=args.steps, step_m=args.step_m)
    write_traverse(args.site, args.out, config, sensors=sensors, seed=args.seed)
    return 0


def _datasets(args: argparse.Namespace) -> int:
    from sim.datasets import DATASETS, write_datasets

    which = tuple(s for s in args.which.split(",") if s) if args.which else tuple(DATASETS)
    write_datasets(args.out, which=which, limit=args.limit, seed=args.seed)
    return 0


def build_parser() -> argparse.ArgumentParser:
    """Parser of the three sub-commands."""
    site_defaults, desc_defaults = SiteConfig(), DescentConfig()
    parser = argparse.ArgumentParser(prog="python -m sim", description=__doc__.splitlines()[0])
    parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("site", help="terrain, orbital products and descent frames of one synthetic site")
    p.add_argument("--out", required=True, help="output site directory")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--size-m", type=float, default=site_defaults.size_m, help="site side (m)")
    p.add_argument("--res-m", type=float, default=site_defaults.res_m, help="truth DEM pixel (m)")
    p.add_argument("--sun-az", type=float, default=site_defaults.sun_azimuth_deg, help="deg clockwise from north")
    p.add_argument("--sun-inc", type=float, default=site_defaults.sun_incidence_deg, help="deg from the zenith")
    p.add_argument("--lon", type=float, default=site_defaults.lon0_deg, help="site centre longitude (deg E)")
    p.add_argument("--lat", type=float, default=site_defaults.lat0_deg, help="site centre latitude (deg)")
    p.add_argument("--frames", type=int, default=desc_defaults.n_frames, help="descent frames")
    p.set_defaults(func=_site)

    p = sub.add_parser("traverse", help="rover traverse over a site: poses, odometry, lidar, stereo")
    p.add_argument("--site", required=True, help="a `python -m sim site` directory")
    p.add_argument("--out", required=True, help="output directory (e.g. SITE/traverse)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--steps", type=int, default=TraverseConfig().steps)
    p.add_argument("--step-m", type=float, default=TraverseConfig().step_m)
    p.add_argument("--sensors", default=",".join(SENSORS), help="comma list of lidar,stereo")
    p.set_defaults(func=_traverse)

    p = sub.add_parser("datasets", help="the seed paper's datasets (stereo craters, RSIM, Rumker, Apollo)")
    p.add_argument("--out", required=True)
    p.add_argument("--which", default="", help="comma list of stereo,rsim,rumker,apollo (default: all)")
    p.add_argument("--limit", type=int, default=None, help="at most this many samples per dataset")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=_datasets)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run the command line; errors in the user's input print one line and exit 2."""
    return run_parsed(build_parser().parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
