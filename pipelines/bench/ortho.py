"""bench-ortho: the descent ortho pipeline on held-out ``sim`` sites, scored against the simulator's truth.

Per seed: camera centre / attitude error vs ``descent/cameras.json``, ortho-mosaic registration vs a true
ortho rendered from the truth DEM (dense tile-wise phase correlation band-limited to each tile's source
resolution, next to the earlier full-band correlation and both estimators' floor on a perfect mosaic, see
``ortho_registration``), refined-DEM error under the lowest frames, runtime (wall and CPU).  Prints a
table, writes ``build/bench/ortho.json`` and a residual map ``run_<seed>/residual.png`` per seed.
Development used sim seeds 0-9 only (seed 3 at 1000 m for the current settings); the default seeds are
held out.

    python -m pipelines.bench.ortho [--seeds 1000 1001] [--size-m 1000] [--out build/bench] [--reuse-runs]
"""
from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import rasterio
from scipy.ndimage import map_coordinates

from catalog.atomic import atomic_path, write_text_atomic
from catalog.ortho import OrthoConfig, build_ortho
from catalog.ortho.cameras import FramePose, Intrinsics, read_intrinsics, read_poses

log = logging.getLogger("bench.ortho")

HELD_OUT_SEEDS = (1000, 1001)  # development used seeds 0-9 only
TARGETS = {"center_m": 0.5, "attitude_deg": 0.1, "ortho_rms_m": 0.2, "dem_rms_m": 0.5, "runtime_s": 480.0}


@dataclass(frozen=True)
class ScoringConfig:
    """How the ortho-mosaic is scored.

    tile_px: dense-correlation tile (px of the 0.2 m ortho grid; 64 px = 12.8 m).
    min_response, max_shift_px: a tile whose phase-correlation peak is weaker, or whose shift is larger
        (px), counts as rejected (no true match in the tile) rather than as a shift.
    source_blur: Gaussian sigma of the correlation band limit (and of the floor run's degradation) in
        units of the tile's finest source GSD: the frame pixel footprint (1/sqrt(12) px) and the camera
        PSF (~0.6 px) in quadrature.
    min_blur_px: the band limit is never narrower than this (px): a narrower correlation peak is too
        sharp for an unbiased three-point sub-pixel fit.
    floor_noise: std of the noise (radiance) added to the degraded reference of the estimator-floor run.
    n_lowest: the DEM is scored under the footprints of this many lowest frames.
    """

    tile_px: int = 64
    min_response: float = 0.1
    max_shift_px: float = 8.0
    source_blur: float = 0.7
    min_blur_px: float = 1.0
    floor_noise: float = 0.005
    n_lowest: int = 3


def pose_errors(estimated: dict[str, FramePose], truth: dict[str, FramePose]) -> dict[str, np.ndarray]:
    """Per common frame: camera-centre error (m) and attitude error (deg, angle of R_est R_true^T)."""
    names = sorted(set(estimated) & set(truth))
    centre = np.array([np.linalg.norm(estimated[n].C - truth[n].C) for n in names])
    cos = [(np.trace(estimated[n].R @ truth[n].R.T) - 1) / 2 for n in names]
    return {"names": names, "center_m": centre, "attitude_deg": np.degrees(np.arccos(np.clip(cos, -1, 1)))}


@dataclass
class TileShifts:
    """Dense-correlation result on the ortho grid (pixels): ``centres`` (N, 2) row/col of the accepted tiles,
    their ``offsets`` (N, 2) dx/dy shift of the image against the reference, and ``rejected`` (M, 2) the
    centres of the tiles whose correlation failed."""

    centres: np.ndarray
    offsets: np.ndarray
    rejected: np.ndarray


def band_limited_shift(a: np.ndarray, b: np.ndarray, window: np.ndarray,
                       sigma_px: float) -> tuple[float, float, float]:
    """(dx, dy) shift (px) of tile ``b`` against tile ``a`` and the peak response (0..1), by phase
    correlation whose whitened cross-power spectrum is band-limited by a Gaussian of ``sigma_px`` (px).

    Whitening gives every frequency unit weight, so frequencies a blurred tile does not carry add only
    noise; the Gaussian band limit drops them and makes the correlation peak a Gaussian of width
    ``sigma_px``, whose centre a three-point log-parabola fit per axis locates without the whole-pixel bias
    of a centroid.  ``sigma_px = 0`` is plain phase correlation (OpenCV's estimator).
    """
    if sigma_px <= 0:
        (dx, dy), response = cv2.phaseCorrelate(a - a.mean(), b - b.mean(), window)
        return dx, dy, response
    fa = np.fft.fft2((a - a.mean()) * window)
    fb = np.fft.fft2((b - b.mean()) * window)
    cross = fb * np.conj(fa)
    cross /= np.maximum(np.abs(cross), 1e-12)
    fy, fx = np.meshgrid(np.fft.fftfreq(a.shape[0]), np.fft.fftfreq(a.shape[1]), indexing="ij")
    gain = np.exp(-2.0 * np.pi ** 2 * sigma_px ** 2 * (fx ** 2 + fy ** 2))
    surface = np.fft.ifft2(cross * gain).real / gain.mean()
    r, c = np.unravel_index(np.argmax(surface), surface.shape)

    def vertex(m: float, z: float, p: float) -> float:
        lm, lz, lp = np.log(np.maximum([m, z, p], 1e-9))
        denom = lm - 2 * lz + lp
        return 0.0 if denom >= 0 else float(np.clip(0.5 * (lm - lp) / denom, -0.5, 0.5))

    h, w = surface.shape
    dy = r + vertex(surface[r - 1, c], surface[r, c], surface[(r + 1) % h, c])
    dx = c + vertex(surface[r, c - 1], surface[r, c], surface[r, (c + 1) % w])
    dy, dx = (dy + h / 2) % h - h / 2, (dx + w / 2) % w - w / 2
    return float(dx), float(dy), float(surface[r, c])


def registration_offsets(image: np.ndarray, reference: np.ndarray, tile_px: int = 64,
                         min_response: float = 0.1, max_shift_px: float = 8.0,
                         sigma_px: float | np.ndarray = 0.0) -> TileShifts:
    """Dense correlation: per fully valid tile the (dx, dy) shift (px) of ``image`` against ``reference``.

    Tiles (``tile_px`` square) with NaN in either image or no texture are skipped; tiles whose correlation
    failed (peak response < ``min_response`` or a shift beyond ``max_shift_px``, i.e. no true match within
    the tile) are counted as rejected.  ``sigma_px`` (scalar or one value per tile row/column) band-limits
    the correlation (``band_limited_shift``); 0 is OpenCV's plain phase correlation.
    """
    window = cv2.createHanningWindow((tile_px, tile_px), cv2.CV_64F)
    sigma = np.broadcast_to(np.asarray(sigma_px, float), (image.shape[0] // tile_px, image.shape[1] // tile_px))
    centres, out, rejected = [], [], []
    for r in range(0, image.shape[0] - tile_px + 1, tile_px):
        for c in range(0, image.shape[1] - tile_px + 1, tile_px):
            a = reference[r:r + tile_px, c:c + tile_px].astype(np.float64)
            b = image[r:r + tile_px, c:c + tile_px].astype(np.float64)
            if not (np.isfinite(a).all() and np.isfinite(b).all()) or a.std() < 1e-6 or b.std() < 1e-6:
                continue
            dx, dy, response = band_limited_shift(a, b, window, sigma[r // tile_px, c // tile_px])
            centre = (r + 0.5 * tile_px, c + 0.5 * tile_px)
            if response >= min_response and np.hypot(dx, dy) <= max_shift_px:
                centres.append(centre)
                out.append((dx, dy))
            else:
                rejected.append(centre)
    return TileShifts(np.asarray(centres, float).reshape(-1, 2), np.asarray(out, float).reshape(-1, 2),
                      np.asarray(rejected, float).reshape(-1, 2))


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


def source_gsd(poses: list[FramePose], intr: Intrinsics, xyz: np.ndarray) -> np.ndarray:
    """Per map point (N, 3, m): the finest ground sample distance (m/px, depth / focal length) among the
    frames that image it; inf where no frame does."""
    gsd = np.full(len(xyz), np.inf)
    for pose in poses:
        uv, depth = pose.project(intr.K, xyz)
        seen = ((depth > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= intr.width - 1) & (uv[:, 1] >= 0)
                & (uv[:, 1] <= intr.height - 1))
        gsd[seen] = np.minimum(gsd[seen], depth[seen] / intr.fx)
    return gsd


def blur_by_tile(image: np.ndarray, sigma_tiles: np.ndarray, tile_px: int) -> np.ndarray:
    """``image`` with each ``tile_px`` tile Gaussian-blurred by its own sigma (px, ``sigma_tiles`` per tile
    row/column; 0 leaves it unchanged).  NaN-aware (normalised convolution); NaN pixels stay NaN."""
    valid = np.isfinite(image)
    filled = np.where(valid, image, 0.0)
    out = image.copy()
    levels = np.unique(np.round(2 * sigma_tiles) / 2)  # 0.5 px steps
    for sigma in levels[levels > 0]:
        num = cv2.GaussianBlur(filled, (0, 0), sigma)
        den = cv2.GaussianBlur(valid.astype(np.float64), (0, 0), sigma)
        blurred = np.where(valid, num / np.maximum(den, 1e-9), np.nan)
        for tr, tc in zip(*np.nonzero(np.round(2 * sigma_tiles) / 2 == sigma)):
            win = np.s_[tr * tile_px:(tr + 1) * tile_px, tc * tile_px:(tc + 1) * tile_px]
            out[win] = blurred[win]
    return out


def _shift_stats(shifts: TileShifts, res_m: float, prefix: str) -> dict:
    shift_m = np.hypot(shifts.offsets[:, 0], shifts.offsets[:, 1]) * res_m
    n = len(shift_m)
    return {f"{prefix}_rms_m": float(np.sqrt(np.mean(shift_m ** 2))) if n else None,
            f"{prefix}_median_m": float(np.median(shift_m)) if n else None,
            f"{prefix}_tiles": n, f"{prefix}_tiles_rejected": int(len(shifts.rejected))}


def residual_png(path: Path, ortho: np.ndarray, shifts: dict[str, TileShifts], res_m: float) -> None:
    """Tile shift magnitudes (m) of the scored and the full-band correlation over the mosaic, rejected
    tiles marked, and the scored shift vectors (exaggerated)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    step = max(1, max(ortho.shape) // 1500)
    extent = (0, ortho.shape[1] * res_m, ortho.shape[0] * res_m, 0)
    fig, axes = plt.subplots(1, 3, figsize=(21, 7.5))
    for ax, name in zip(axes, ("matched", "full_band", "matched")):
        ax.imshow(np.nan_to_num(ortho[::step, ::step]), cmap="gray", extent=extent)
        sh = shifts[name]
        if ax is axes[2]:
            ax.quiver(sh.centres[:, 1] * res_m, sh.centres[:, 0] * res_m, sh.offsets[:, 0], -sh.offsets[:, 1],
                      color="yellow", angles="xy", scale_units="xy", scale=0.05, width=0.0015)
            ax.set_title("scored (matched) shift vectors, x 100")
            continue
        mag = np.hypot(sh.offsets[:, 0], sh.offsets[:, 1]) * res_m
        art = ax.scatter(sh.centres[:, 1] * res_m, sh.centres[:, 0] * res_m, c=mag, s=5, marker="s", cmap="magma",
                         vmin=0, vmax=0.6)
        ax.scatter(sh.rejected[:, 1] * res_m, sh.rejected[:, 0] * res_m, c="cyan", s=5, marker="x")
        rms = np.sqrt(np.mean(mag ** 2)) if len(mag) else np.nan
        ax.set_title(f"{name} correlation: |shift| (m), RMS {rms:.3f} m; x = rejected")
        fig.colorbar(art, ax=ax, fraction=0.046)
    for ax in axes:
        ax.set_xlabel("east of mosaic edge (m)")
        ax.set_ylabel("south of mosaic edge (m)")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=70, format="png")
    plt.close(fig)


def ortho_registration(ortho: np.ndarray, ref: np.ndarray, tile_gsd_m: np.ndarray, res_m: float,
                       cfg: ScoringConfig, seed: int) -> tuple[dict, dict[str, TileShifts]]:
    """Dense-correlation scores of ``ortho`` against the true ortho ``ref`` (same grid, ``res_m`` m/px).

    ``matched`` (the scored metric): phase correlation band-limited to the source resolution of each tile
    (Gaussian sigma = ``cfg.source_blur`` x finest source GSD ``tile_gsd_m``, at least ``cfg.min_blur_px``;
    ``band_limited_shift``); ``full_band`` (the earlier metric, unchanged): OpenCV's plain phase
    correlation.  ``floor_*``: the same two estimators on the reference degraded to the source resolution
    (Gaussian blur, plus noise) against the reference itself, i.e. their error on a perfect mosaic.
    """
    ref = np.where(np.isfinite(ortho), ref, np.nan)
    source = cfg.source_blur * np.where(np.isfinite(tile_gsd_m), tile_gsd_m, 0.0) / res_m
    degraded = blur_by_tile(ref, source, cfg.tile_px)
    degraded = degraded + np.random.default_rng(seed).normal(0.0, cfg.floor_noise, ref.shape)
    band = np.maximum(source, cfg.min_blur_px)
    runs = {"matched": (ortho, band), "full_band": (ortho, 0.0),
            "floor_matched": (degraded, band), "floor_full_band": (degraded, 0.0)}
    scores, shifts = {}, {}
    for name, (image, sigma) in runs.items():
        shifts[name] = registration_offsets(image, ref, cfg.tile_px, cfg.min_response, cfg.max_shift_px, sigma)
        scores.update(_shift_stats(shifts[name], res_m, f"ortho_{name}"))
    return scores, shifts


def evaluate(site_dir: Path, out_dir: Path, report: dict, seed: int, cfg: ScoringConfig = ScoringConfig()) -> dict:
    """Scores of one ``build_ortho`` run against the site's truth; also writes ``out_dir/residual.png``."""
    truth = read_poses(site_dir / "descent" / "cameras.json")
    errs = pose_errors(read_poses(out_dir / "cameras.json"), truth)
    intr = read_intrinsics(site_dir / "descent")
    tdem, ttf = _read(site_dir / "truth" / "dem.tif")
    ortho, otf = _read(out_dir / "ortho.tif")
    ref_img, rtf = true_ortho(site_dir, otf.a)
    ref = _resample_onto(ref_img, rtf, ortho.shape, otf)
    tiles = (ortho.shape[0] // cfg.tile_px, ortho.shape[1] // cfg.tile_px)
    trow, tcol = (np.indices(tiles) + 0.5) * cfg.tile_px
    tx, ty = otf @ (tcol.ravel(), trow.ravel())
    tc, tr = ~ttf @ (tx, ty)
    tz = map_coordinates(tdem, [tr - 0.5, tc - 0.5], order=1, mode="nearest")
    tile_gsd = source_gsd(list(truth.values()), intr, np.column_stack([tx, ty, tz])).reshape(tiles)
    scores, shifts = ortho_registration(ortho, ref, tile_gsd, otf.a, cfg, seed)
    residual_png(out_dir / "residual.png", ortho, shifts, otf.a)

    dem, dtf = _read(out_dir / "dem.tif")
    href = _resample_onto(tdem, ttf, dem.shape, dtf)
    lowest = sorted(truth.values(), key=lambda p: p.C[2])[:cfg.n_lowest]
    rows, cols = np.indices(dem.shape)
    x, y = dtf @ (cols + 0.5, rows + 0.5)
    pts = np.column_stack([x.ravel(), y.ravel(), np.nan_to_num(href).ravel()])
    under = np.isfinite(source_gsd(lowest, intr, pts)).reshape(dem.shape)
    ok = under & np.isfinite(dem) & np.isfinite(href)
    dz = dem[ok] - href[ok]
    return {
        "n_frames": report["n_frames"], "n_registered": report["n_registered"], "partial": report["partial"],
        "center_m_mean": float(errs["center_m"].mean()), "center_m_max": float(errs["center_m"].max()),
        "attitude_deg_mean": float(errs["attitude_deg"].mean()),
        "attitude_deg_max": float(errs["attitude_deg"].max()),
        "ortho_rms_m": scores["ortho_matched_rms_m"], "ortho_median_m": scores["ortho_matched_median_m"],
        "ortho_tiles": scores["ortho_matched_tiles"], "ortho_tiles_rejected": scores["ortho_matched_tiles_rejected"],
        **scores,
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
        rows[seed] = evaluate(site, out, report, seed)
    keys = ["n_registered", "center_m_mean", "attitude_deg_mean", "ortho_rms_m", "ortho_median_m",
            "ortho_floor_matched_rms_m", "ortho_full_band_rms_m", "ortho_floor_full_band_rms_m", "dem_rms_m",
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
