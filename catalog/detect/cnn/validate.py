"""Validation of the crater CNN on held-out NAC tiles and held-out synthetic renderings.

``python -m catalog.detect.cnn.validate`` prints P/R/F1 overall and by diameter bin and writes
``build/bench/detect_cnn.json``. Scoring follows ``catalog.detect.matching`` (circle rule, tol 0.25 D,
floor 1.5 px, greedy by confidence). Every detection is matched against every labelled crater; recall
counts true craters >= ``d_min_px`` and precision counts detections >= ``d_min_px``, so a crater just
under the cut that is found just over it is neither a miss nor a false alarm.
"""
from __future__ import annotations

import argparse
import json
import logging
import os
import sys
import time
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from catalog.atomic import write_text_atomic
from catalog.detect.cnn.detector import COLUMNS, CnnDetector
from catalog.detect.cnn.nac import DEFAULT_NAC_DIR, VALIDATION_TILES, load_nac_sources
from catalog.detect.cnn.sources import Source
from catalog.detect.cnn.synthetic import DEFAULT_CACHE, load_synthetic
from catalog.detect.matching import match_detections

log = logging.getLogger(__name__)

DIAMETER_BINS_PX: tuple[float, ...] = (8.0, 12.0, 16.0, 24.0, 48.0, 96.0, 1e9)


@dataclass
class Matched:
    """Matching of detections to true craters, possibly pooled over images.

    det: (n, 4) ``col, row, diameter_px, confidence``; det_truth: (n,) index of the matched true
    crater or -1; truth_d: (m,) true diameters, pixels; truth_counted: (m,) False for "don't care"
    craters (faint synthetic ones): they are not missed when undetected, and a detection on one is
    not counted at all.
    """

    det: np.ndarray
    det_truth: np.ndarray
    truth_d: np.ndarray
    truth_counted: np.ndarray

    @classmethod
    def pool(cls, parts: list["Matched"]) -> "Matched":
        """Concatenate the matchings of several images (true-crater indices are offset)."""
        offsets = np.cumsum([0] + [len(p.truth_d) for p in parts])[:-1]
        det_truth = [np.where(p.det_truth >= 0, p.det_truth + o, -1) for p, o in zip(parts, offsets)]
        return cls(np.concatenate([p.det for p in parts]).reshape(-1, 4), np.concatenate(det_truth).astype(int),
                   np.concatenate([p.truth_d for p in parts]), np.concatenate([p.truth_counted for p in parts]))


def match_source(det: pd.DataFrame, source: Source) -> Matched:
    """Match one image's detections (a CnnDetector frame) to the craters of ``source``."""
    arr = det[list(COLUMNS)].to_numpy(float)
    truth = np.concatenate([source.craters, source.ignored]).reshape(-1, 3).astype(float)
    counted = np.arange(len(truth)) < len(source.craters)
    result = match_detections(arr[:, :3], arr[:, 3], truth)
    return Matched(arr, result.det_truth_index, truth[:, 2], counted)


def scores(m: Matched, d_min_px: float = 8.0, min_confidence: float = 0.0,
           bins: tuple[float, ...] = DIAMETER_BINS_PX) -> dict:
    """Precision, recall and F1 overall (D >= ``d_min_px``) and per diameter bin, keeping detections
    with confidence >= ``min_confidence``. Greedy matching runs highest confidence first, so the
    matches of the kept detections are those of the full matching."""
    keep = m.det[:, 3] >= min_confidence
    det_truth = m.det_truth[keep]
    counted_det = (det_truth < 0) | m.truth_counted[np.maximum(det_truth, 0)]
    det_d, det_truth = m.det[keep, 2][counted_det], det_truth[counted_det]
    matched = np.zeros(len(m.truth_d), dtype=bool)
    matched[det_truth[det_truth >= 0]] = True
    truth_d = np.where(m.truth_counted, m.truth_d, np.nan)

    def prf(det_sel: np.ndarray, truth_sel: np.ndarray) -> dict:
        n_det, n_truth = int(det_sel.sum()), int(truth_sel.sum())
        p = float((det_truth[det_sel] >= 0).sum()) / n_det if n_det else float("nan")
        r = float(matched[truth_sel].sum()) / n_truth if n_truth else float("nan")
        f1 = 2 * p * r / (p + r) if n_det and n_truth and p + r > 0 else float("nan")
        return {"n_det": n_det, "n_truth": n_truth, "precision": p, "recall": r, "f1": f1}

    out = prf(det_d >= d_min_px, truth_d >= d_min_px)
    out["bins"] = [{"d_min": lo, "d_max": hi, **prf((det_d >= lo) & (det_d < hi), (truth_d >= lo) & (truth_d < hi))}
                   for lo, hi in zip(bins[:-1], bins[1:])]
    return out


def evaluate(detector: CnnDetector, sources: list[Source], resolution_m: float = 0.5) -> Matched:
    """Run ``detector`` on every source and pool the matchings."""
    return Matched.pool([match_source(detector.detect(s.image, resolution_m), s) for s in sources])


def measure_speed(detector: CnnDetector, image: np.ndarray, repeats: int = 3) -> dict:
    """Median wall and CPU (all threads) time of ``detector.detect`` on ``image``: seconds and
    megapixels per second (``mpx_per_s`` wall, ``mpx_per_cpu_s``)."""
    detector.detect(image[:256, :256], 0.5)  # warm-up: first-call kernel selection
    walls, cpus = [], []
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        detector.detect(image, 0.5)
        walls.append(time.perf_counter() - wall)
        cpus.append(time.process_time() - cpu)
    wall_s, cpu_s = float(np.median(walls)), float(np.median(cpus))
    return {"wall_s": wall_s, "cpu_s": cpu_s, "mpx_per_s": image.size / 1e6 / wall_s,
            "mpx_per_cpu_s": image.size / 1e6 / cpu_s}


def _table(title: str, result: dict) -> str:
    lines = [title, f"{'D px':>12} {'n_truth':>8} {'n_det':>7} {'P':>6} {'R':>6} {'F1':>6}"]
    rows = [{"d_min": 8.0, "d_max": np.inf, **{k: result[k] for k in ("n_truth", "n_det", "precision", "recall",
                                                                       "f1")}}] + result["bins"]
    for r in rows:
        hi = ">=" + f"{r['d_min']:.0f}" if not np.isfinite(r["d_max"]) or r["d_max"] > 1e8 else \
            f"{r['d_min']:.0f}-{r['d_max']:.0f}"
        lines.append(f"{hi:>12} {r['n_truth']:8d} {r['n_det']:7d} {r['precision']:6.3f} {r['recall']:6.3f} "
                     f"{r['f1']:6.3f}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Command line entry point (see the module docstring)."""
    from catalog.detect.cnn import DEFAULT_WEIGHTS

    parser = argparse.ArgumentParser(prog="python -m catalog.detect.cnn.validate", description=__doc__.splitlines()[0])
    parser.add_argument("--weights", type=Path, default=DEFAULT_WEIGHTS)
    parser.add_argument("--nac-dir", type=Path, default=DEFAULT_NAC_DIR)
    parser.add_argument("--sim-seeds", type=int, nargs=2, default=(1000, 1012), metavar=("FIRST", "STOP"),
                        help="held-out synthetic seeds [FIRST, STOP) (1000 1012; training uses 0..63)")
    parser.add_argument("--cache", type=Path, default=DEFAULT_CACHE)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("build/bench/detect_cnn.json"))
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s")
    try:
        detector = CnnDetector(args.weights, threads=args.threads)
        nac = load_nac_sources(args.nac_dir, list(VALIDATION_TILES))
    except (ValueError, FileNotFoundError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    sim = load_synthetic(range(*args.sim_seeds), args.cache)
    report = {"weights": str(args.weights), "min_confidence": detector.config.min_confidence,
              "nac_validation_tiles": list(VALIDATION_TILES), "sim_seeds": list(args.sim_seeds),
              "nac": scores(evaluate(detector, nac)), "sim": scores(evaluate(detector, sim))}
    mosaic = np.tile(nac[0].image, (3, 3))[:2000, :2000]
    report["speed"] = {"image_px": list(mosaic.shape), "threads": args.threads,
                       "load_average_1min": os.getloadavg()[0]}
    for flips in (True, False):
        detector.config = replace(detector.config, flip_tta=flips)
        report["speed"]["flip_tta" if flips else "no_flip_tta"] = measure_speed(detector, mosaic)
    print(_table(f"NAC validation tiles ({', '.join(VALIDATION_TILES)})", report["nac"]))
    print(_table(f"Held-out synthetic images (sim seeds {args.sim_seeds[0]}-{args.sim_seeds[1] - 1})", report["sim"]))
    for key in ("flip_tta", "no_flip_tta"):
        sp = report["speed"][key]
        print(f"speed ({key}, 2000 x 2000 NAC mosaic, {args.threads} threads, load "
              f"{report['speed']['load_average_1min']:.1f}): {sp['wall_s']:.2f} s wall ({sp['mpx_per_s']:.2f} Mpx/s), "
              f"{sp['cpu_s']:.2f} s CPU ({sp['mpx_per_cpu_s']:.2f} Mpx per CPU-s)")
    write_text_atomic(args.out, json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
