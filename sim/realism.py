"""Realism evidence: synthetic NAC-like tiles against real LRO NAC tiles (``python -m sim.realism``).

For each chosen real tile (``../shared/data/lro_nac_ce4/train``, 0.5 m/px, 800 x 800) the sun azimuth is
estimated from the labelled craters (the dark half of a crater faces the sun) and the incidence is chosen so the
shadow fraction matches; a synthetic 400 m site is rendered under that sun. Writes side-by-side images,
intensity histograms, radially averaged power spectra and mean crater appearance (rotated so the sun is to the
right) as PNGs, plus the numbers as JSON.
"""
from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path

import cv2
import matplotlib
import numpy as np
import pandas as pd

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from catalog.atomic import atomic_path, write_text_atomic  # noqa: E402
from sim.orbital import orbital_image  # noqa: E402
from sim.terrain import TerrainConfig, make_terrain  # noqa: E402

log = logging.getLogger(__name__)

REAL_DIR = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "lro_nac_ce4" / "train"
RES_M = 0.5
INCIDENCES = (45.0, 55.0, 62.0, 67.0, 71.0, 74.0, 77.0, 80.0, 83.0)
PATCH = 48


def read_real(png: Path) -> tuple[np.ndarray, pd.DataFrame]:
    """A real tile (float32) and its labels with columns x, y (centre, px) and d (diameter, px)."""
    image = cv2.imread(str(png), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise FileNotFoundError(f"{png}: cannot read image")
    labels = pd.read_csv(png.with_suffix(".txt"), sep=None, engine="python")
    x, y, w = labels.iloc[:, 1].to_numpy(), labels.iloc[:, 2].to_numpy(), labels.iloc[:, 3].to_numpy()
    return image.astype(np.float32), pd.DataFrame({"x": x + w / 2, "y": y + w / 2, "d": w})


def shadow_fraction(image: np.ndarray) -> float:
    """Fraction of pixels darker than 25 % of the median (cast shadows)."""
    return float(np.mean(image < 0.25 * np.median(image)))


def sun_azimuth_from_craters(image: np.ndarray, craters: pd.DataFrame) -> float:
    """Image-frame sun azimuth (deg clockwise from up): mean direction of the dark side of craters."""
    vec = np.zeros(2)
    for c in craters[(craters.d >= 12) & (craters.d <= 60)].itertuples():
        r = 0.5 * c.d
        y0, y1, x0, x1 = int(c.y - r), int(c.y + r) + 1, int(c.x - r), int(c.x + r) + 1
        if y0 < 0 or x0 < 0 or y1 > image.shape[0] or x1 > image.shape[1]:
            continue
        patch = image[y0:y1, x0:x1]
        yy, xx = np.mgrid[y0:y1, x0:x1]
        dx, dy = xx - c.x, yy - c.y
        inside = dx * dx + dy * dy <= r * r
        dark = (patch.mean() - patch)[inside]
        norm = np.hypot(dx, dy)[inside] + 1e-6
        vec += [np.sum(dark * dx[inside] / norm), np.sum(dark * -dy[inside] / norm)]
    return float(np.degrees(np.arctan2(vec[0], vec[1])) % 360.0)


def radial_psd(image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(spatial frequency in cycles/m, radially averaged power) of the contrast image I / mean - 1."""
    img = image / image.mean() - 1.0
    window = np.outer(np.hanning(img.shape[0]), np.hanning(img.shape[1]))
    power = np.abs(np.fft.fftshift(np.fft.fft2(img * window))) ** 2
    yy, xx = np.indices(power.shape)
    r = np.hypot(yy - power.shape[0] // 2, xx - power.shape[1] // 2).astype(int)
    prof = np.bincount(r.ravel(), power.ravel()) / np.maximum(np.bincount(r.ravel()), 1)
    k = np.arange(prof.size) / (img.shape[0] * RES_M)
    keep = (k > 0) & (k <= 1.0 / (2 * RES_M))
    return k[keep], prof[keep]


def psd_slope(k: np.ndarray, p: np.ndarray, lo_m: float = 2.0, hi_m: float = 50.0) -> float:
    """Log-log slope of the power spectrum between wavelengths ``lo_m`` and ``hi_m``."""
    sel = (k >= 1 / hi_m) & (k <= 1 / lo_m)
    return float(np.polyfit(np.log(k[sel]), np.log(p[sel]), 1)[0])


def mean_crater(image: np.ndarray, craters: pd.DataFrame, sun_az_deg: float, d_range_px=(16, 40)) -> np.ndarray:
    """Average crater appearance (PATCH x PATCH, in units of the image median), rotated so the sun is on the right."""
    med = float(np.median(image))
    stack = []
    for c in craters[(craters.d >= d_range_px[0]) & (craters.d <= d_range_px[1])].itertuples():
        scale = PATCH / (2.0 * c.d)                     # crater diameter -> half the patch
        rot = cv2.getRotationMatrix2D((float(c.x), float(c.y)), sun_az_deg - 90.0, scale)
        rot[:, 2] += [PATCH / 2 - c.x, PATCH / 2 - c.y]
        patch = cv2.warpAffine(image, rot, (PATCH, PATCH), flags=cv2.INTER_AREA, borderValue=np.nan)
        if np.isfinite(patch).all():
            stack.append(patch / med)
    return np.mean(stack, axis=0) if stack else np.full((PATCH, PATCH), np.nan)


def synthetic_tile(seed: int, sun_az: float, target_shadow: float) -> tuple[np.ndarray, pd.DataFrame, float]:
    """An 800 x 800 NAC-like image of a fresh 400 m site, its craters in image pixels, and the incidence (deg)
    among INCIDENCES whose shadow fraction is nearest ``target_shadow``."""
    terrain = make_terrain(TerrainConfig(size_m=400.0, res_m=0.2), seed=seed)
    images = [orbital_image(terrain, RES_M, sun_az, inc, seed=seed)[0].astype(np.float32) for inc in INCIDENCES]
    best = int(np.argmin([abs(shadow_fraction(im) - target_shadow) for im in images]))
    c = terrain.craters
    craters = pd.DataFrame({"x": (c.x_m - terrain.x_west_m) / RES_M, "y": (terrain.y_north_m - c.y_m) / RES_M,
                            "d": c.diameter_m / RES_M})
    return images[best], craters, INCIDENCES[best]


def _save(fig, path: Path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)


def compare(real_png: Path, seed: int, out_dir: Path) -> dict:
    """All comparisons for one real tile; figures go to ``out_dir`` named after the tile."""
    real, real_craters = read_real(real_png)
    az = sun_azimuth_from_craters(real, real_craters)
    sim, sim_craters, inc = synthetic_tile(seed, az, shadow_fraction(real))
    tag = real_png.stem.split("_")[0]
    # a 400 x 400 px (200 m) crop of each: enough to compare, and keeps copied real imagery small
    crop = (slice(200, 600), slice(200, 600))
    side = np.hstack([real[crop], np.full((400, 8), 255.0), sim[crop]]).astype(np.uint8)
    with atomic_path(out_dir / f"sim_nac_vs_real_{tag}.png") as tmp:
        cv2.imwrite(str(tmp), side)
    k_r, p_r = radial_psd(real)
    k_s, p_s = radial_psd(sim)
    crater_r = mean_crater(real, real_craters, az)
    crater_s = mean_crater(sim, sim_craters, az)

    fig, axes = plt.subplots(1, 4, figsize=(17, 3.8))
    bins = np.linspace(0, 3, 121)
    axes[0].hist(real.ravel() / np.median(real), bins, histtype="step", density=True, label="real NAC")
    axes[0].hist(sim.ravel() / np.median(sim), bins, histtype="step", density=True, label="synthetic")
    axes[0].set(xlabel="I / median", ylabel="density", title="intensity histogram")
    axes[0].legend()
    axes[1].loglog(k_r, p_r, label=f"real (slope {psd_slope(k_r, p_r):.2f})")
    axes[1].loglog(k_s, p_s, label=f"synthetic (slope {psd_slope(k_s, p_s):.2f})")
    axes[1].set(xlabel="spatial frequency (cycles/m)", ylabel="power", title="radial power spectrum")
    axes[1].legend()
    for ax, crater, name in ((axes[2], crater_r, "real"), (axes[3], crater_s, "synthetic")):
        ax.imshow(crater, cmap="gray", vmin=0, vmax=2)
        ax.set_title(f"mean {name} crater (8-20 m), sun right")
        ax.axis("off")
    fig.suptitle(f"{real_png.name}: sun azimuth {az:.0f} deg (from crater shading), incidence {inc:.0f} deg (fit)")
    _save(fig, out_dir / f"sim_stats_{tag}.png")
    row = PATCH // 2
    return {
        "tile": real_png.name, "sun_azimuth_deg": az, "sun_incidence_deg": inc,
        "shadow_fraction": {"real": shadow_fraction(real), "synthetic": shadow_fraction(sim)},
        "contrast_std": {"real": float(np.std(real / np.median(real))),
                         "synthetic": float(np.std(sim / np.median(sim)))},
        "psd_slope_2_50m": {"real": psd_slope(k_r, p_r), "synthetic": psd_slope(k_s, p_s)},
        "crater_profile_sun_axis": {"real": np.round(crater_r[row], 3).tolist(),
                                    "synthetic": np.round(crater_s[row], 3).tolist()},
        "crater_profile_correlation": float(np.corrcoef(crater_r[row], crater_s[row])[0, 1]),
        "labelled_craters_per_km2_ge_5m": {
            "real": float(np.sum(real_craters.d * RES_M >= 5) / 0.16),
            "synthetic_truth": float(np.sum(sim_craters.d * RES_M >= 5) / 0.16)},
    }


def main(argv: list[str] | None = None) -> int:
    """Compare a few real tiles; writes docs/img/sim_*.png and a JSON summary."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="docs/img", help="folder for the PNGs")
    parser.add_argument("--json", default="build/realism/realism.json")
    parser.add_argument("--tiles", type=int, default=3, help="how many real tiles to compare")
    parser.add_argument("--seed0", type=int, default=1000)
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    tiles = sorted(REAL_DIR.glob("*.png"))[: args.tiles]
    if not tiles:
        raise SystemExit(f"error: {REAL_DIR}: no real NAC tiles found")
    results = [compare(png, args.seed0 + k, Path(args.out)) for k, png in enumerate(tiles)]
    write_text_atomic(args.json, json.dumps(results, indent=2) + "\n")
    for r in results:
        print(f"{r['tile']}: az {r['sun_azimuth_deg']:.0f} inc {r['sun_incidence_deg']:.0f} | shadow "
              f"{r['shadow_fraction']['real']:.3f}/{r['shadow_fraction']['synthetic']:.3f} | contrast "
              f"{r['contrast_std']['real']:.2f}/{r['contrast_std']['synthetic']:.2f} | PSD slope "
              f"{r['psd_slope_2_50m']['real']:.2f}/{r['psd_slope_2_50m']['synthetic']:.2f} | crater profile r "
              f"{r['crater_profile_correlation']:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
