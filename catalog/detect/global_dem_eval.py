"""``python -m catalog.detect.global_dem_eval``: the global-DEM detector on LOLA LDEM_4 vs Head 2010, by region
and confidence cut.

Runs :func:`catalog.detect.global_dem.detect_global_dem_craters` once on the whole grid, prepared as
the detection pipeline prepares global grids, and scores it with the project's rule
(``catalog.detect.scoring``; Head craters >= 8 px, |lat| <= 60) for each longitude range and each
cut of ``--cuts``. The detector's defaults were tuned on 0-90 E only: report 90-180 E.
"""
from __future__ import annotations

import argparse
import json
import logging
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from catalog.atomic import write_text_atomic
from catalog.detect.eval_sets import lola_scene
from catalog.detect.global_dem import (
    DEFAULT_SCORER_WEIGHTS,
    GlobalDemConfig,
    circle_hypotheses,
    detect_global_dem_craters,
    prepare_global_height,
    select_craters,
)
from catalog.detect.global_dem_model import ScorerEnsemble, load_scorer, scorer_info
from catalog.detect.grid import PixelGrid
from catalog.detect.scoring import score_scene, summarize

LOG = logging.getLogger(__name__)


def detect_lola(lola_dir: Path, config: GlobalDemConfig | None = None, twofold: bool = False) -> pd.DataFrame:
    """Detections (raster pixels, confidence) on LDEM_4 with ``config`` (default ``GlobalDemConfig()``),
    date-line padding removed.

    ``twofold``: score every hypothesis centred in one member's training longitudes by the mean of the
    other members of the ensemble scorer (:func:`twofold_scores`), hypotheses elsewhere not at all, so
    the training half itself is scored by models that did not see it (the tuning measurement).
    """
    config = config or GlobalDemConfig()
    scene = lola_scene(lola_dir, (0.0, 180.0))
    grid = PixelGrid.build(scene.dem.shape, transform=scene.transform, crs=scene.crs)
    height, x_scale, pad = prepare_global_height(scene.dem, grid)
    source = str(lola_dir / "LDEM_4.LBL")
    if twofold:
        circles, profiles = circle_hypotheses(height, config, x_scale, source, grid.resolution_m)
        lon = np.mod((circles[:, 0] - pad + 0.5) / (grid.shape[1] / 360.0), 360.0)
        score = twofold_scores(config.weights or DEFAULT_SCORER_WEIGHTS, profiles, circles[:, 2], lon)
        found = select_craters(circles, profiles, score, grid.resolution_m, config, x_scale)
    else:
        found = detect_global_dem_craters(height, config, x_scale=x_scale, source=source,
                                          resolution_m=grid.resolution_m)
    found["image_col_px"] -= pad
    inside = (found["image_col_px"] >= -0.5) & (found["image_col_px"] < grid.shape[1] - 0.5)
    return found[inside].reset_index(drop=True)


def twofold_scores(weights: Path, profiles: np.ndarray, diameter_px: np.ndarray, lon_deg: np.ndarray) -> np.ndarray:
    """Scores (k,) of hypotheses by the members of the ensemble at ``weights`` that were not trained at their
    longitude (``lon_deg``, E, 0-360): the mean over the members whose training longitudes exclude it;
    hypotheses outside every member's training longitudes (not part of the two-fold set) get 0."""
    scorer = load_scorer(weights)
    lons = [m["train_lon"] for m in scorer_info(weights).get("members", [])]
    if not isinstance(scorer, ScorerEnsemble) or len(lons) != len(scorer.members):
        raise ValueError(f"{weights}: two-fold scoring needs an ensemble whose members record their train_lon")
    trained = np.array([(lon_deg >= west) & (lon_deg < east) for west, east in lons])  # (members, k)
    total = np.zeros(len(profiles))
    count = np.zeros(len(profiles))
    for member, here in zip(scorer.members, trained):
        sel = np.flatnonzero(trained.any(axis=0) & ~here)
        total[sel] += member.score(profiles[sel], diameter_px[sel])
        count[sel] += 1
    return np.where(count > 0, total / np.maximum(count, 1), 0.0).astype(np.float32)


def score_lola(found: pd.DataFrame, lola_dir: Path, lon_range: tuple[float, float]) -> dict:
    """:func:`scoring.summarize` of detections against Head 2010 in ``lon_range`` (|lat| <= 60, D >= 8 px)."""
    scene = lola_scene(lola_dir, lon_range)
    det = found[["image_col_px", "image_row_px", "image_diameter_px"]].to_numpy(float)
    keep = (det[:, 2] >= scene.min_det_px) & scene.det_region(det)
    scored = score_scene(scene.metric(det), found["confidence"].to_numpy(float), scene.metric(scene.truth),
                         scene.truth_keep, keep)
    return summarize([scored])


def write_overlay(found: pd.DataFrame, lola_dir: Path, lon_range: tuple[float, float], path: Path) -> None:
    """PNG of the hillshaded DEM in ``lon_range`` (|lat| <= 62) with Head craters >= 8 px matched (green) or
    missed (red), false alarms (yellow, dashed) and Head craters < 8 px (cyan, dotted); ellipses are circles
    on the ground drawn on the equirectangular grid."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LightSource
    from matplotlib.patches import Ellipse

    from catalog.atomic import atomic_path
    from catalog.detect.matching import MatchConfig, match_detections
    scene = lola_scene(lola_dir, lon_range)
    px_per_deg = scene.dem.shape[1] / 360.0
    det = found[["image_col_px", "image_row_px", "image_diameter_px"]].to_numpy(float)
    result = match_detections(scene.metric(det), found["confidence"].to_numpy(float), scene.metric(scene.truth),
                              MatchConfig())
    false_alarm = (det[:, 2] >= scene.min_det_px) & scene.det_region(det) & ~result.det_tp
    c0, c1 = (np.array(lon_range) * px_per_deg).astype(int)
    r0, r1 = int((90 - 62) * px_per_deg), int((90 + 62) * px_per_deg)
    shade = LightSource(azdeg=315, altdeg=35).hillshade(scene.dem[r0:r1, c0:c1].astype(float),
                                                        vert_exag=1.0 / scene.resolution_m)
    fig, ax = plt.subplots(figsize=(0.035 * (c1 - c0) + 1, 0.035 * (r1 - r0) + 1), dpi=90)
    ax.imshow(shade, cmap="gray", extent=(c0 - 0.5, c1 - 0.5, r1 - 0.5, r0 - 0.5))

    def draw(circles: np.ndarray, **style: object) -> None:
        for col, row, d in circles:
            if c0 <= col < c1 and r0 <= row < r1:
                stretch = max(np.cos(np.radians(90.0 - (row + 0.5) / px_per_deg)), 0.2)
                ax.add_patch(Ellipse((col, row), d / stretch, d, fill=False, **style))

    truth, keep = scene.truth, scene.truth_keep
    draw(truth[~keep & (truth[:, 2] >= 4)], ec="cyan", ls=":", lw=0.6)
    draw(truth[keep & result.truth_matched], ec="lime", lw=1.2)
    draw(truth[keep & ~result.truth_matched], ec="red", lw=1.8)
    draw(det[false_alarm], ec="yellow", ls="--", lw=1.5)
    ax.set_xlim(c0 - 0.5, c1 - 0.5)
    ax.set_ylim(r1 - 0.5, r0 - 0.5)
    ax.set_title(f"LDEM_4 {lon_range[0]:.0f}-{lon_range[1]:.0f} E vs Head 2010: green matched, red missed, "
                 "yellow false alarm, cyan Head < 8 px", fontsize=9)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    """Print P / R / F1 per region and cut; write the JSON report."""
    parser = argparse.ArgumentParser(prog="python -m catalog.detect.global_dem_eval", description=__doc__.splitlines()[0])
    parser.add_argument("--lola", type=Path, default=Path("../shared/data/lola"))
    parser.add_argument("--weights", type=Path, default=None, help="scorer weights (default: the shipped ones)")
    parser.add_argument("--regions", default="0-90,90-180,0-180", help="comma-separated W-E longitude ranges")
    parser.add_argument("--cuts", default="0.5,0.6,0.7,0.8,0.9", help="confidence cuts to score")
    parser.add_argument("--out", type=Path, default=Path("build/bench/detect_lola.json"))
    parser.add_argument("--twofold", action="store_true",
                        help="score each ensemble member's training longitudes by the other members (see "
                             "detect_lola); use with --regions covering only those longitudes, e.g. 0-90")
    parser.add_argument("--overlay", type=Path, default=None,
                        help="also write a PNG overlay of the first region at the default cut")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    regions = [tuple(float(v) for v in r.split("-")) for r in args.regions.split(",")]
    cuts = [float(c) for c in args.cuts.split(",")]
    default = GlobalDemConfig()
    start = time.perf_counter()
    found = detect_lola(args.lola, replace(default, weights=args.weights, min_confidence=min(cuts)), args.twofold)
    seconds = time.perf_counter() - start
    rows = []
    for cut in cuts:
        for lon_range in regions:
            s = score_lola(found[found["confidence"] >= cut], args.lola, lon_range)
            rows.append({"cut": cut, "lon_range": list(lon_range), "precision": s["precision"], "recall": s["recall"],
                         "f1": s["f1"], "n_truth": s["n_truth"], "n_det": s["n_det"],
                         "diameter_error_rel_median_abs": s["diameter_error_rel_median_abs"],
                         "by_diameter_px": s["by_diameter_px"], "default_cut": cut == default.min_confidence})
    print(f"LOLA LDEM_4 vs Head 2010 (D >= 8 px, |lat| <= 60), detection {seconds:.1f} s; default cut "
          f"{default.min_confidence}")
    print(f"{'cut':>5} {'lon E':>9} {'n_truth':>7} {'n_det':>6} {'P':>6} {'R':>6} {'F1':>6} {'|dD|/D':>7}")
    for r in rows:
        dd = r["diameter_error_rel_median_abs"]
        print(f"{r['cut']:>5.2f} {r['lon_range'][0]:>4.0f}-{r['lon_range'][1]:<4.0f} {r['n_truth']:>7} {r['n_det']:>6} "
              f"{r['precision']:>6.3f} {r['recall']:>6.3f} {r['f1']:>6.3f} {'-' if dd is None else f'{dd:.3f}':>7}")
    report = {"detect_seconds": seconds, "weights": str(args.weights or "default"), "twofold": args.twofold, "rows": rows,
              "load_average_1min": float(Path("/proc/loadavg").read_text().split()[0])}
    write_text_atomic(args.out, json.dumps(report, indent=2) + "\n")
    if args.overlay:
        write_overlay(found[found["confidence"] >= default.min_confidence], args.lola, regions[0], args.overlay)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
