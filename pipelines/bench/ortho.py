"""bench-ortho: the descent ortho pipeline on held-out ``sim`` sites, scored against the simulator's truth.

Per seed: camera centre / attitude error vs ``descent/cameras.json``, ortho-mosaic registration vs a true
ortho rendered from the truth DEM (dense tile-wise phase correlation), refined-DEM error under the lowest
frames, runtime (wall and CPU).  Prints a table and writes ``build/bench/ortho.json``.

    python -m pipelines.bench.ortho [--seeds 1000 1001] [--size-m 1000] [--out build/bench] [--reuse-runs]
"""
from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import rasterio
from scipy.ndimage import map_coordinates

from catalog.atomic import write_text_atomic
from catalog.ortho import OrthoConfig, build_ortho
from catalog.ortho.cameras import FramePose, read_intrinsics, read_poses

log = logging.getLogger("bench.ortho")

HELD_OUT_SEEDS = (1000, 1001)  # development used seeds 0-9 only
TARGETS = {"center_m": 0.5, "attitude_deg": 0.1, "ortho_rms_m": 0.2, "dem_rms_m": 0.5, "runtime_s": 480.0}


def pose_errors(estimated: dict[str, FramePose], truth: dict[str, FramePose]) -> dict[str, np.ndarray]:
    """Per common frame: camera-centre error (m) and attitude error (deg, angle of R_est R_true^T)."""
    names = sorted(set(estimated) & set(truth))
    centre = np.array([np.linalg.norm(estimated[n].C - truth[n].C) for n in names])
    cos = [(np.trace(estimated[n].R @ truth[n].R.T) - 1) / 2 for n in names]
    return {"names": names, "center_m": centre, "attitude_deg": np.degrees(np.arccos(np.clip(cos, -1, 1)))}


def registration_offsets(image: np.ndarray, reference: np.ndarray, tile_px: int = 64,
                         min_response: float = 0.1, max_shift_px: float = 8.0) -> tuple[np.ndarray, int]:
    """Dense correlation: per fully valid tile the (dx, dy) shift (px) of ``image`` against ``reference``.

    Tiles (``tile_px`` square) with NaN in either image or no texture are skipped; tiles whose correlation
    failed (peak response < ``min_response`` or a shift beyond ``max_shift_px``, i.e. no true match within
    the tile) are counted as rejected.  Returns (offsets (N, 2), number of rejected tiles).
    """
    window = cv2.createHanningWindow((tile_px, tile_px), cv2.CV_64F)
    out, rejected = [], 0
    for r in range(0, image.shape[0] - tile_px + 1, tile_px):
        for c in range(0, image.shape[1] - tile_px + 1, tile_px):
            a = reference[r:r + tile_px, c:c + tile_px].astype(np.float64)
            b = image[r:r + tile_px, c:c + tile_px].astype(np.float64)
            if not (np.isfinite(a).all() and np.isfinite(b).all()) or a.std() < 1e-6 or b.std() < 1e-6:
                continue
            (dx, dy), response = cv2.phaseCorrelate(a - a.mean(), b - b.mean(), window)
            if response >= min_response and np.hypot(dx, dy) <= max_shift_px:
                out.append((dx, dy))
            else:
                rejected += 1
    return np.asarray(out, float).reshape(-1, 2), rejected


def _read(path: Path):
    with rasterio.open(path) as ds:
        return ds.read(1).astype(np.float64), ds.transform


def _resample_onto(src: np.ndarray, src_tf, dst_shape: tuple[int, int], dst_tf) -> np.ndarray:
    rows, cols = np.indices(dst_shape)
    x, y = dst_tf @ (cols + 0.5, rows + 0.5)
    c, r = ~src_tf @ (x, y)
    return map_coordinates(src, [r - 0.5, c - 0.5], order=1, cval=np.nan)


def _site_sun(site_dir: Path) -> tuple[float, float]:
    sun = json.loads((site_dir / "site.json").read_text())["sun"]
    return float(sun["azimuth_deg"]), float(sun["incidence_deg"])


def true_ortho(site_dir: Path, res_m: float) -> tuple[np.ndarray, object]:
    """Radiance of the truth DEM (and albedo, when the site has one) rendered nadir at ``res_m`` with the
    site's sun by sim.render.render_ortho; returns (image, transform)."""
    from sim.render import render_ortho  # benchmark-only dependency on the simulator

    dem, tf = _read(site_dir / "truth" / "dem.tif")
    albedo = _read(site_dir / "truth" / "albedo.tif")[0] if (site_dir / "truth" / "albedo.tif").is_file() else None
    factor = int(round(res_m / tf.a))
    if factor > 1:
        size = (dem.shape[1] // factor, dem.shape[0] // factor)
        dem = cv2.resize(dem, size, interpolation=cv2.INTER_AREA)
        albedo = None if albedo is None else cv2.resize(albedo, size, interpolation=cv2.INTER_AREA)
        tf = tf * tf.scale(factor)
    az, inc = _site_sun(site_dir)
    return render_ortho(dem, tf.a, az, inc, albedo=albedo), tf


def evaluate(site_dir: Path, out_dir: Path, report: dict, n_lowest: int = 3) -> dict:
    """Scores of one ``build_ortho`` run against the site's truth."""
    truth = read_poses(site_dir / "descent" / "cameras.json")
    errs = pose_errors(read_poses(out_dir / "cameras.json"), truth)
    ortho, otf = _read(out_dir / "ortho.tif")
    ref_img, rtf = true_ortho(site_dir, otf.a)
    ref = _resample_onto(ref_img, rtf, ortho.shape, otf)
    offsets, rejected = registration_offsets(ortho, np.where(np.isfinite(ortho), ref, np.nan))
    shift_m = np.hypot(offsets[:, 0], offsets[:, 1]) * otf.a
    dem, dtf = _read(out_dir / "dem.tif")
    tdem, ttf = _read(site_dir / "truth" / "dem.tif")
    href = _resample_onto(tdem, ttf, dem.shape, dtf)
    intr = read_intrinsics(site_dir / "descent")
    lowest = sorted(truth.values(), key=lambda p: p.C[2])[:n_lowest]
    rows, cols = np.indices(dem.shape)
    x, y = dtf @ (cols + 0.5, rows + 0.5)
    under = np.zeros(dem.shape, bool)
    pts = np.column_stack([x.ravel(), y.ravel(), np.nan_to_num(href).ravel()])
    for pose in lowest:
        uv, depth = pose.project(intr.K, pts)
        under |= ((depth > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < intr.width) & (uv[:, 1] >= 0)
                  & (uv[:, 1] < intr.height)).reshape(dem.shape)
    ok = under & np.isfinite(dem) & np.isfinite(href)
    dz = dem[ok] - href[ok]
    return {
        "n_frames": report["n_frames"], "n_registered": report["n_registered"], "partial": report["partial"],
        "center_m_mean": float(errs["center_m"].mean()), "center_m_max": float(errs["center_m"].max()),
        "attitude_deg_mean": float(errs["attitude_deg"].mean()),
        "attitude_deg_max": float(errs["attitude_deg"].max()),
        "ortho_rms_m": float(np.sqrt(np.mean(shift_m ** 2))) if len(offsets) else None,
        "ortho_median_m": float(np.median(shift_m)) if len(offsets) else None,
        "ortho_tiles": int(len(offsets)), "ortho_tiles_rejected": int(rejected),
        "dem_rms_m": float(np.sqrt(np.mean(dz ** 2))), "dem_bias_m": float(dz.mean()),
        "control_rms_m": report["control_rms_m"], "reprojection_rms_px": report["reprojection_rms_px"],
        "runtime_s": report["runtime_s"], "cpu_s": report.get("cpu_s"),
    }


def _make_site(site_dir: Path, seed: int, size_m: float) -> None:
    if (site_dir / "descent" / "cameras.json").is_file():
        return
    cmd = [sys.executable, "-m", "sim", "site", "--out", str(site_dir), "--seed", str(seed), "--size-m", str(size_m)]
    log.info("generating site: %s", " ".join(cmd))
    subprocess.run(cmd, check=True)


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark; prints the table and writes ``<out>/ortho.json``."""
    ap = argparse.ArgumentParser(prog="python -m pipelines.bench.ortho", description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=list(HELD_OUT_SEEDS))
    ap.add_argument("--size-m", type=float, default=1000.0)
    ap.add_argument("--out", type=Path, default=Path("build/bench"))
    ap.add_argument("--reuse-runs", action="store_true", help="score existing runs instead of rebuilding them")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    rows = {}
    for seed in args.seeds:
        site, out = args.out / "ortho" / f"site_{seed}", args.out / "ortho" / f"run_{seed}"
        _make_site(site, seed, args.size_m)
        if args.reuse_runs and (out / "report.json").is_file():
            report = json.loads((out / "report.json").read_text())
        else:
            report = build_ortho(site / "descent", site / "orbital" / "nac.tif", site / "orbital" / "dtm.tif", out,
                                 OrthoConfig(seed=seed))
        rows[seed] = evaluate(site, out, report)
    keys = ["n_registered", "center_m_mean", "attitude_deg_mean", "ortho_rms_m", "ortho_median_m", "dem_rms_m",
            "runtime_s", "cpu_s"]
    median = {k: float(np.median([r[k] for r in rows.values() if r[k] is not None])) for k in keys}
    print(f"{'seed':>6} " + " ".join(f"{k:>18}" for k in keys))
    for seed, r in rows.items():
        print(f"{seed:>6} " + " ".join(f"{r[k]:>18.3f}" if r[k] is not None else f"{'-':>18}" for k in keys))
    print(f"{'median':>6} " + " ".join(f"{median[k]:>18.3f}" for k in keys))
    met = {"all_registered": all(r["n_registered"] == r["n_frames"] for r in rows.values()),
           "center_m": median["center_m_mean"] <= TARGETS["center_m"],
           "attitude_deg": median["attitude_deg_mean"] <= TARGETS["attitude_deg"],
           "ortho_rms_m": median["ortho_rms_m"] <= TARGETS["ortho_rms_m"],
           "dem_rms_m": median["dem_rms_m"] <= TARGETS["dem_rms_m"],
           "runtime_s": median["runtime_s"] <= TARGETS["runtime_s"]}
    print("targets met: " + ", ".join(f"{k}={'yes' if v else 'NO'}" for k, v in met.items()))
    write_text_atomic(args.out / "ortho.json", json.dumps(
        {"seeds": {str(s): r for s, r in rows.items()}, "median": median, "targets": TARGETS, "met": met}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
