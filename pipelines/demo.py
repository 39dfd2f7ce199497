"""``make demo``: the whole LunarNav job end to end on the embedded default site.

1. builds the default site's crater catalog (``pipelines.map``: synthetic site, orbital detection,
   descent SfM ortho-mosaic, high-resolution detection, merge, GeoParquet export),
2. writes its QA report (``pipelines.qa``),
3. drives a rover across it in closed loop (``pipelines.traverse``: lidar/stereo crater detection,
   particle filter and parametric matcher against the built catalog),
4. prints what it achieved.
"""
from __future__ import annotations

import argparse
import logging
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pipelines.cli import configure_logging

log = logging.getLogger("pipelines.demo")


def _timed(label: str, fn: Callable[[], Any]) -> tuple[Any, float]:
    """Run ``fn`` and log its wall time in seconds."""
    log.info("== %s ==", label)
    t0 = time.perf_counter()
    result = fn()
    elapsed = time.perf_counter() - t0
    log.info("%s done in %.1f s", label, elapsed)
    return result, elapsed


def main(argv: list[str] | None = None) -> int:
    """Run the demo on ``--site`` (default ``demo``); returns a process exit code."""
    parser = argparse.ArgumentParser(prog="python -m pipelines.demo", description=__doc__.splitlines()[0])
    parser.add_argument("--site", default="demo", help="site config name under pipelines/sites/ (default: demo)")
    parser.add_argument("--build-root", default="build", help="where site outputs go (default: build)")
    args = parser.parse_args(argv)
    build_root = Path(args.build_root)
    configure_logging()

    from pipelines.map import build_site_catalog
    from pipelines.qa import build_qa_report
    from pipelines.traverse import format_traverse_table, run_traverse

    t_start = time.perf_counter()
    catalog_summary, t_map = _timed("crater catalog (make map)",
                                    lambda: build_site_catalog(args.site, build_root=build_root))
    qa_path, t_qa = _timed("QA report (make qa)", lambda: build_qa_report(args.site, build_root=build_root))
    traverse_summary, t_trav = _timed("closed-loop traverse (make traverse)",
                                      lambda: run_traverse(args.site, build_root=build_root))
    total = time.perf_counter() - t_start

    print()
    print(f"LunarNav demo on site '{args.site}'")
    print(f"  catalog: {catalog_summary.get('n_craters', '?')} craters in {catalog_summary.get('n_tiles', '?')} tiles"
          f" -> {catalog_summary.get('catalog_dir', '?')}  ({t_map:.0f} s)")
    if "f1" in catalog_summary:
        min_d = catalog_summary.get("min_diameter_m", float("nan"))
        print(f"  catalog vs simulator truth (craters D >= {min_d:.1f} m, whole site): precision "
              f"{catalog_summary['precision']:.3f}, recall {catalog_summary['recall']:.3f}, "
              f"F1 {catalog_summary['f1']:.3f}")
    print(f"  QA report: {qa_path}  ({t_qa:.0f} s)")
    print(f"  traverse ({t_trav:.0f} s):")
    print(format_traverse_table(traverse_summary))
    print(f"  total {total / 60:.1f} min")
    return 0


if __name__ == "__main__":
    sys.exit(main())
