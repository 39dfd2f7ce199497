"""``python -m catalog.detect.evaluate``: detector scores on held-out data, printed and saved as JSON.

Sections: held-out sim sites (image only, and image + DTM), the NAC validation tiles, LOLA LDEM_4
vs Head et al. 2010, the independent metre-scale DEM generator, and end-to-end speed. Matching
rule and "don't care" handling: ``catalog.detect.matching`` and ``catalog.detect.scoring``. Each image section
runs the CNN in the label style of its truth (``catalog.detect.label_styles``): "nac" on the NAC tiles, "visible"
on the sim sites when the weights have it.
"""
from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections.abc import Callable, Iterable
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd

from catalog.atomic import atomic_path, write_text_atomic
from catalog.detect.eval_sets import (SIM_SEED0, Scene, eval_terrain_scenes, lola_scene, nac_scenes, nac_val_tiles,
                                      sim_scenes)
from catalog.detect.matching import MatchConfig, match_detections
from catalog.detect.pipeline import DetectConfig, detect_craters, load_cnn
from catalog.detect.scoring import ScoredSet, score_scene, summarize

LOG = logging.getLogger(__name__)
REPO_ROOT = Path(__file__).resolve().parents[2]
SHARED_DATA = REPO_ROOT.parent / "shared" / "data"

#: (section, metric key, comparison, threshold) from issue 4; a section may be a path into the report
#: ("nac_fused/protocols/size_cut_both"), a key may name a diameter bin ("recall@8-12": its row of by_diameter_px)
TARGETS = [
    ("nac_fused", "f1", ">=", 0.80), ("nac_fused", "recall@8-12", ">=", 0.70),
    ("nac_fused/protocols/size_cut_both", "f1", ">=", 0.80),
    ("nac_fused/protocols/size_cut_both", "recall@8-12", ">=", 0.70),
    ("nac_fused/protocols/every_detection", "f1", ">=", 0.80),
    ("eval_terrain_dem", "recall", ">=", 0.85), ("eval_terrain_dem", "precision", ">=", 0.80),
    ("lola_dem", "recall", ">=", 0.85), ("lola_dem", "precision", ">=", 0.80),
    ("sim_fused_image", "f1", ">=", 0.95), ("sim_fused_image", "diameter_error_rel_median_abs", "<=", 0.05),
    ("sim_fused_image", "depth_error_rel_median_abs", "<=", 0.30),
    ("sim_fused_image_dtm", "depth_error_rel_median_abs", "<=", 0.15),
    ("speed", "mpx_per_s", ">=", 2.0),
]


def sim_label_style(config: DetectConfig) -> str:
    """The CNN label style the sim sections use: "visible" (the sim truth's convention) when ``config``'s weights
    have it, else "nac" (logged). The detector it loads is the one the sections then reuse (``load_cnn``'s cache)."""
    try:
        load_cnn(config.cnn_weights, config.cnn_threads, "visible")
    except ValueError as exc:
        LOG.warning("sim sections score the 'nac' label style: %s", exc)
        return "nac"
    return "visible"


def run_detector(scene: Scene, method: str, config: DetectConfig = DetectConfig()) -> tuple[pd.DataFrame, float]:
    """``detect_craters`` on one scene's inputs; returns its table and the wall time (s)."""
    start = time.perf_counter()
    found = detect_craters(image=scene.image, dem=scene.dem, resolution_m=None if scene.crs else scene.resolution_m,
                           sun_azimuth_deg=scene.sun_azimuth_deg, sun_incidence_deg=scene.sun_incidence_deg,
                           method=method, transform=scene.transform, crs=scene.crs, config=config)
    return found, time.perf_counter() - start


def score_detections(scene: Scene, found: pd.DataFrame
                     ) -> tuple[ScoredSet, dict[str, ScoredSet], dict[str, ScoredSet]]:
    """Score one scene's detector table ``found`` against ``truth_keep``, each ``extra_truth_keep`` subset and under
    each of the scene's stricter ``protocols``; returns those scored sets (the last two keyed by subset / protocol
    name)."""
    det = found[["image_col_px", "image_row_px", "image_diameter_px"]].to_numpy(float)
    det_keep = det[:, 2] >= scene.min_det_px
    if scene.det_region is not None:
        det_keep &= scene.det_region(det)
    truth = scene.truth
    if scene.metric is not None:
        det, truth = scene.metric(det), scene.metric(truth)
    depth_px = found["depth_m"].to_numpy(float) / scene.resolution_m
    confidence = found["confidence"].to_numpy(float)

    def score(keep: np.ndarray, protocol: str = "dont_care") -> ScoredSet:
        return score_scene(det, confidence, truth, keep, det_keep, det_depth=depth_px,
                           truth_depth=scene.truth_depth_px, protocol=protocol)
    return (score(scene.truth_keep), {k: score(keep) for k, keep in scene.extra_truth_keep.items()},
            {p: score(scene.truth_keep, p) for p in scene.protocols})


def evaluate_section(scenes: Iterable[Scene], method: str, name: str, config: DetectConfig = DetectConfig(),
                     on_detected: Callable[[Scene, pd.DataFrame], None] | None = None) -> dict:
    """Score ``method`` (with ``config``) on every scene; the summary adds per-scene F1, timings, under
    ``truth_sets`` the summary against each of the scenes' ``extra_truth_keep`` subsets and under ``protocols``
    the summary under each of their stricter scoring protocols. ``on_detected(scene, found)`` is called with each
    scene's detector table (e.g. to draw it)."""
    scored, per_scene, extra, strict = [], [], {}, {}
    for scene in scenes:
        found, elapsed = run_detector(scene, method, config)
        if on_detected is not None:
            on_detected(scene, found)
        s, others, protocols = score_detections(scene, found)
        one = summarize([s])
        per_scene.append({"scene": scene.name, "f1": one["f1"], "precision": one["precision"],
                          "recall": one["recall"], "seconds": round(elapsed, 2), **scene.info})
        LOG.info("%s %s: P=%.3f R=%.3f F1=%.3f (%.1f s)", name, scene.name, one["precision"], one["recall"],
                 one["f1"], elapsed)
        scored.append(s)
        for key, other in others.items():
            extra.setdefault(key, []).append(other)
        for key, other in protocols.items():
            strict.setdefault(key, []).append(other)
    summary = summarize(scored)
    summary["method"] = method
    summary["label_style"] = config.cnn_label_style if method != "classical" else None
    summary["scenes"] = per_scene
    summary["median_scene_f1"] = float(np.median([p["f1"] for p in per_scene])) if per_scene else None
    if extra:
        summary["truth_sets"] = {key: summarize(sets) for key, sets in extra.items()}
    if strict:
        summary["protocols"] = {key: summarize(sets) for key, sets in strict.items()}
    return summary


#: speed variants: name -> (method, config); "fused" is the default of the CLI and the map pipeline,
#: "fused_one_worker" the same on one thread (what the two-worker layout gains), "fused_no_flip" the fast setting
SPEED_VARIANTS = {"fused": ("fused", DetectConfig()), "fused_one_worker": ("fused", DetectConfig(workers=1)),
                  "fused_no_flip": ("fused", DetectConfig(cnn_flip_tta=False)),
                  "classical": ("classical", DetectConfig())}


def measure_speed(size_px: int = 2000, repeats: int = 2) -> dict:
    """Wall and CPU time of each :data:`SPEED_VARIANTS` entry on a sim image of ``size_px``^2 at 0.5 m/px
    (1 km^2 for 2000); the top-level keys are the default "fused" variant's. Also records whether the CNN ran
    in bfloat16 (native on this CPU: ~1.6x the float32 speed) and the load, since both move the figure."""
    from sim.orbital import orbital_image
    from sim.terrain import TerrainConfig, make_terrain
    terrain = make_terrain(TerrainConfig(size_m=size_px * 0.5, res_m=0.5), seed=9999)
    image, _ = orbital_image(terrain, 0.5, 135.0, 70.0, seed=9999)
    mpx = image.size / 1e6
    variants = {}
    for name, (method, config) in SPEED_VARIANTS.items():
        walls, cpus = [], []
        for _ in range(repeats):
            wall, cpu = time.perf_counter(), time.process_time()
            detect_craters(image=image, resolution_m=0.5, sun_azimuth_deg=135.0, sun_incidence_deg=70.0,
                           method=method, config=config)
            walls.append(time.perf_counter() - wall)
            cpus.append(time.process_time() - cpu)
        variants[name] = {"wall_s_median": float(np.median(walls)), "cpu_s_median": float(np.median(cpus)),
                          "mpx_per_s": mpx / float(np.median(walls)), "mpx_per_cpu_s": mpx / float(np.median(cpus))}
        LOG.info("speed %s: %.2f s wall, %.2f s CPU", name, variants[name]["wall_s_median"],
                 variants[name]["cpu_s_median"])
    from catalog.detect.cnn.detector import native_bfloat16
    return {"image_px": list(image.shape), **variants["fused"], "variants": variants,
            "load_average_1min": _load_average(), "cnn_bfloat16": native_bfloat16()}


def _overlay(scene: Scene, path: str | Path, scale: int, circles: list[tuple[np.ndarray, tuple[int, int, int]]]
             ) -> None:
    """PNG of ``scene.image`` (contrast-stretched, upscaled ``scale`` x) with each (k, 3) pixel circle set drawn in
    its BGR colour, written atomically."""
    import cv2
    if scene.image is None:
        raise ValueError(f"scene {scene.name}: no image to draw on")
    image = np.asarray(scene.image, float)
    lo, hi = np.percentile(image, [0.5, 99.5])
    gray = np.clip((image - lo) / max(hi - lo, 1e-9) * 255.0, 0, 255).astype(np.uint8)
    canvas = cv2.cvtColor(cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST),
                          cv2.COLOR_GRAY2BGR)
    for circ, colour in circles:
        for col, row, diameter in np.asarray(circ, float).reshape(-1, 3):
            centre = (int(round((col + 0.5) * scale)), int(round((row + 0.5) * scale)))
            cv2.circle(canvas, centre, int(round(0.5 * diameter * scale)), colour, 1, cv2.LINE_AA)
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), canvas):
            raise ValueError(f"{path}: cannot write the PNG")


def write_truth_overlay(scene: Scene, path: str | Path, scale: int = 2) -> None:
    """PNG of ``scene.image`` (upscaled ``scale`` x) with the scored truth circles in green and the truth circles
    above the size cut that scoring drops (``extra_truth_keep["all"]`` minus ``truth_keep``) in red."""
    large = scene.extra_truth_keep.get("all", scene.truth_keep)
    _overlay(scene, path, scale, [(scene.truth[large & ~scene.truth_keep], (0, 0, 255)),
                                  (scene.truth[scene.truth_keep], (0, 200, 0))])


def write_score_overlay(scene: Scene, found: pd.DataFrame, path: str | Path, scale: int = 2) -> None:
    """PNG of how ``found`` (detector output on ``scene``) scores under the don't-care rule: scored truth found by
    a detection at or above the size cut in green, found only by a smaller detection in cyan (what the stricter
    protocols count as missed), missed in red; false alarms (detections at or above the cut matching nothing) in
    yellow."""
    det = found[["image_col_px", "image_row_px", "image_diameter_px"]].to_numpy(float)
    res = match_detections(det, found["confidence"].to_numpy(float), scene.truth, MatchConfig(rule="circle"))
    big = det[:, 2] >= scene.min_det_px
    by_big = np.zeros(len(scene.truth), bool)
    by_big[res.det_truth_index[res.det_tp & big]] = True
    keep = scene.truth_keep
    _overlay(scene, path, scale, [(scene.truth[keep & ~res.truth_matched], (0, 0, 255)),
                                  (scene.truth[keep & res.truth_matched & ~by_big], (255, 255, 0)),
                                  (scene.truth[keep & by_big], (0, 200, 0)),
                                  (det[big & ~res.det_tp], (0, 220, 255))])


def target_value(report: dict, section: str, key: str) -> float | None:
    """The measured value of a ``TARGETS`` entry in ``report``, or None when that section was not run: ``section``
    is a "/"-separated path of keys, ``key`` a metric or "metric@lo-hi" for the by-diameter row starting at lo."""
    node: object = report
    for part in section.split("/"):
        node = node.get(part) if isinstance(node, dict) else None
    if not isinstance(node, dict):
        return None
    metric, _, size_bin = key.partition("@")
    if not size_bin:
        return node.get(metric)
    lo = float(size_bin.split("-")[0])
    return next((row.get(metric) for row in node.get("by_diameter_px", []) if row["d_min"] == lo), None)


def _load_average() -> float | None:
    try:
        return float(Path("/proc/loadavg").read_text().split()[0])
    except OSError:
        return None


def _format_section(name: str, s: dict) -> str:
    style = f", {s['label_style']} style" if s.get("label_style") else ""
    lines = [f"== {name} ({s['method']}{style}, {s['n_scenes']} scenes) ==",
             f"P {s['precision']:.3f}  R {s['recall']:.3f}  F1 {s['f1']:.3f}  | box-IoU rule: "
             + (f"P {s['box_precision']:.3f} R {s['box_recall']:.3f} F1 {s['box_f1']:.3f}"
                if s.get("box_f1") is not None else "n/a"),
             f"truth {s['n_truth']}, detections {s['n_det']}, matched {s['n_tp']}; median centre error "
             f"{_fmt(s['centre_error_rel_median'])} D, |dD|/D {_fmt(s['diameter_error_rel_median_abs'])} "
             f"(bias {_fmt(s['diameter_error_rel_median'])}), |d depth|/depth {_fmt(s['depth_error_rel_median_abs'])}"
             f" (n={s['n_depth']})",
             f"{'D px':>12} {'n_truth':>8} {'n_det':>6} {'P':>6} {'R':>6} {'F1':>6}"]
    for row in s["by_diameter_px"]:
        hi = "inf" if row["d_max"] is None else f"{row['d_max']:.0f}"
        lines.append(f"{row['d_min']:>6.0f}-{hi:<5} {row['n_truth']:>8} {row['n_det']:>6} {_fmt(row['precision']):>6} "
                     f"{_fmt(row['recall']):>6} {_fmt(row['f1']):>6}")
    return "\n".join(lines)


def _fmt(value: float | None) -> str:
    return "-" if value is None else f"{value:.3f}"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m catalog.detect.evaluate", description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="build/bench/detect.json", help="JSON report path")
    parser.add_argument("--quick", action="store_true", help="fewer scenes (a few minutes)")
    parser.add_argument("--sections", default="sim,nac,lola,eval_terrain,speed",
                        help="comma-separated subset of sim,nac,lola,eval_terrain,speed")
    parser.add_argument("--sim-seed0", type=int, default=SIM_SEED0,
                        help=f"first held-out sim seed (default {SIM_SEED0}; seeds below 1000 were used for tuning)")
    parser.add_argument("--sim-sites", type=int, default=None, help="number of sim sites (default 6, --quick 2)")
    parser.add_argument("--weights", type=Path, default=None,
                        help="CNN weights (a crater_cnn.pt beside its config.json) for the sim and nac sections "
                             "(default: models/crater_cnn)")
    parser.add_argument("--truth-overlay", default=None, metavar="PNG",
                        help="also write the first sim site's image with its scored (green) and dropped (red) truth")
    parser.add_argument("--nac-overlay", default=None, metavar="PNG",
                        help="also write the first NAC validation tile with its labels found (green), found only by "
                             "a detection under 8 px (cyan) and missed (red), and the false alarms (yellow)")
    return parser


def _run_sections(args: argparse.Namespace) -> dict:
    """Every wanted section whose data is present (``args.sections``), as the report's entries."""
    wanted = set(args.sections.split(","))
    n_sim, n_terrain = (2, 3) if args.quick else (6, 10)
    n_sim = args.sim_sites if args.sim_sites is not None else n_sim
    config = DetectConfig(cnn_weights=args.weights)
    fused = "fused" if load_cnn(args.weights)[0] is not None else "classical"
    if fused == "classical":
        LOG.warning("CNN weights absent: 'fused' sections run the classical detectors only")
    report: dict = {"quick": args.quick, "fused_method": fused,
                    "weights": None if args.weights is None else str(args.weights)}
    if args.truth_overlay:
        write_truth_overlay(next(sim_scenes(1, seed0=args.sim_seed0)), args.truth_overlay)
        LOG.info("wrote %s", args.truth_overlay)
    if "sim" in wanted:
        report["sim_seeds"] = [args.sim_seed0, args.sim_seed0 + n_sim - 1]
        report["sim_label_style"] = sim_label_style(config) if fused != "classical" else None
        sim_config = replace(config, cnn_label_style=report["sim_label_style"] or "nac")
        report["sim_fused_image"] = evaluate_section(sim_scenes(n_sim, seed0=args.sim_seed0), fused, "sim",
                                                     sim_config)
        report["sim_fused_image_dtm"] = evaluate_section(sim_scenes(n_sim, with_dtm=True, seed0=args.sim_seed0),
                                                         fused, "sim+dtm", sim_config)
    nac_dir = SHARED_DATA / "lro_nac_ce4" / "train"
    if "nac" in wanted and nac_dir.is_dir():
        tiles = nac_val_tiles(REPO_ROOT)
        report["nac_tiles"] = tiles

        def draw_first(scene: Scene, found: pd.DataFrame) -> None:
            if args.nac_overlay and scene.name == tiles[0]:
                write_score_overlay(scene, found, args.nac_overlay)
                LOG.info("wrote %s", args.nac_overlay)
        report["nac_fused"] = evaluate_section(nac_scenes(nac_dir, tiles), fused, "nac", config, draw_first)
        if fused != "classical":
            report["nac_classical"] = evaluate_section(nac_scenes(nac_dir, tiles), "classical", "nac")
    lola_dir = SHARED_DATA / "lola"
    if "lola" in wanted and lola_dir.is_dir():
        # the global-DEM settings were tuned on 0-90 E; 90-180 E is held out (per-scene scores)
        report["lola_dem"] = evaluate_section([lola_scene(lola_dir, (0.0, 90.0)), lola_scene(lola_dir, (90.0, 180.0))],
                                              "classical", "lola")
    if "eval_terrain" in wanted:
        report["eval_terrain_dem"] = evaluate_section(eval_terrain_scenes(n_terrain), "classical", "eval-terrain")
    if "speed" in wanted:
        report["speed"] = measure_speed(repeats=1 if args.quick else 3)
    return report


def _print_sections(report: dict) -> None:
    """The scored sections' tables and the speed readings, as text."""
    for name, section in report.items():
        if isinstance(section, dict) and "by_diameter_px" in section:
            print(_format_section(name, section))
            for key, other in section.get("truth_sets", {}).items():
                print(_format_section(f"{name} [{key} truth]", {**other, "method": section["method"],
                                                                 "label_style": section.get("label_style")}))
            for key, other in section.get("protocols", {}).items():
                print(f"   {name} scored {key}: P {other['precision']:.3f}  R {other['recall']:.3f}  "
                      f"F1 {other['f1']:.3f}  (detections {other['n_det']}, matched {other['n_tp']})")
    if "speed" in report:
        sp = report["speed"]
        print(f"== speed == {sp['image_px']} px fused: {sp['wall_s_median']:.2f} s wall ({sp['mpx_per_s']:.2f} Mpx/s), "
              f"{sp['cpu_s_median']:.2f} s CPU, load average {sp['load_average_1min']}, "
              f"CNN in {'bfloat16' if sp['cnn_bfloat16'] else 'float32'}")
        for name, v in sp["variants"].items():
            print(f"   {name:<14} {v['wall_s_median']:.2f} s wall ({v['mpx_per_s']:.2f} Mpx/s), "
                  f"{v['cpu_s_median']:.2f} s CPU")


def _check_targets(report: dict) -> list[dict]:
    """Each of :data:`TARGETS` with its measured value and whether it is met (None: not run); printed as a table."""
    rows = []
    print("== targets ==")
    for section, key, op, threshold in TARGETS:
        value = target_value(report, section, key)
        met = None if value is None else (value >= threshold if op == ">=" else value <= threshold)
        rows.append({"section": section, "metric": key, "target": f"{op} {threshold}", "value": value, "met": met})
        print(f"{section:>38} {key:<32} {op} {threshold:<5} measured {_fmt(value):>7}  "
              f"{'MET' if met else ('not met' if met is not None else 'not run')}")
    return rows


def main(argv: list[str] | None = None) -> int:
    """Run every evaluation section whose data is present; write the JSON report."""
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    logging.getLogger("catalog.detect.classical_image").setLevel(logging.WARNING)
    report = _run_sections(args)
    _print_sections(report)
    report["targets"] = _check_targets(report)
    write_text_atomic(args.out, json.dumps(report, indent=2, default=float))
    print(f"wrote {args.out}")
    return 0

if __name__ == "__main__":
    sys.exit(main())
