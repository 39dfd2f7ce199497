"""``python -m pipelines.qa --site NAME``: static HTML QA report of a built catalog (``make qa``).

Writes ``build/NAME/qa/index.html`` and its PNGs (a resumable stage like the map's): crater overlays on
the orbital map and the descent ortho, cumulative SFD and R-plot with a power-law fit next to real
counts (``../shared/data/crater_counts/*.scc``), precision/recall/F1 by diameter and error histograms
against the truth when the site has one (and the centre errors against the catalogued ``sigma_xy_m``),
CNN-vs-classical agreement, ortho coverage, per-tile counts and a table of the numbers.
"""
from __future__ import annotations

import argparse
import html
import json
import logging
import sys
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import matplotlib
import numpy as np
import pandas as pd
import rasterio
from matplotlib.collections import EllipseCollection
from matplotlib.colors import Normalize
from matplotlib.figure import Figure
from matplotlib.patches import Rectangle
from matplotlib.ticker import NullFormatter
from rasterio.windows import bounds as window_bounds
from rasterio.windows import from_bounds

from catalog.atomic import write_text_atomic
from catalog.db import read_catalog
from catalog.db.evaluate import compare_to_truth
from catalog.db.position_sigma import calibration_by_source
from catalog.db.exports import read_scc
from catalog.db.sfd import cumulative_sfd, fit_power_law, r_plot, rollover_diameter, sqrt2_bins
from catalog.detect.matching import MatchConfig, match_detections
from pipelines.map import BUILD_ROOT, EVAL_MIN_DIAMETER_PX, site_build_dir
from pipelines.stage_config import load_map_config
from pipelines.stage_detect import DEFAULT_DETECTOR, detector_name, read_dem_window, resolve_detector
from pipelines.stage_ortho import COVERAGE_TIF, ORTHO_TIF, has_ortho
from pipelines.stage_site import SiteInputs, load_site_inputs
from pipelines.cli import configure_logging, run_job
from pipelines.stages import Stage, StageContext, run_stage

log = logging.getLogger("pipelines.qa")

REFERENCE_COUNTS = Path(__file__).resolve().parents[2] / "shared" / "data" / "crater_counts"


@dataclass(frozen=True)
class QAConfig:
    """Report settings.

    crop_m: side of the zoomed overlay crops, metres (120); overview_px: longest side of the overview
    image (1000); min_diameter_px: smallest orbital diameter scored against truth, in orbital pixels (4);
    fit_min_diameter_px: the power law is fitted above max(this many orbital pixels, the SFD rollover) (10);
    agreement_crop_m: side of the orbital crop on which CNN and classical are run separately (200);
    dpi: PNG resolution (100); reference_counts: folder of real ``.scc`` counts (skipped if absent).
    """

    crop_m: float = 120.0
    overview_px: int = 1000
    min_diameter_px: float = EVAL_MIN_DIAMETER_PX
    fit_min_diameter_px: float = 10.0
    agreement_crop_m: float = 200.0
    dpi: int = 100
    reference_counts: str = str(REFERENCE_COUNTS)


def _read_raster(path: Path, box: tuple[float, float, float, float] | None, max_px: int) -> tuple[np.ndarray, list]:
    """A raster (or its window over ``box``) decimated to at most ``max_px`` a side, and its imshow extent."""
    with rasterio.open(path) as src:
        window = from_bounds(*box, transform=src.transform) if box else None
        h, w = (int(round(window.height)), int(round(window.width))) if window else (src.height, src.width)
        scale = max(1.0, max(h, w) / max_px)
        data = src.read(1, window=window, out_shape=(max(1, int(h / scale)), max(1, int(w / scale))),
                        boundless=window is not None, masked=True)
        left, bottom, right, top = box if box else src.bounds
    return data.astype(float).filled(np.nan), [left, right, bottom, top]


def _circles(ax, craters: pd.DataFrame, color: str, width: float) -> None:
    if len(craters):
        d = craters.diameter_m.to_numpy(float)
        ax.add_collection(EllipseCollection(d, d, np.zeros(len(d)), units="xy", facecolors="none", edgecolors=color,
                                            linewidths=width, offsets=craters[["x_m", "y_m"]].to_numpy(),
                                            offset_transform=ax.transData))


def _figure(width: float, height: float, ncols: int = 1):
    """A pyplot-free figure (no global state, no GUI backend) and its axes."""
    fig = Figure(figsize=(width, height))
    return fig, fig.subplots(1, ncols)


def _save(fig: Figure, path: Path, dpi: int) -> str:
    fig.savefig(path, dpi=dpi, bbox_inches="tight")
    return path.name


def plot_overlay(raster: Path, craters: pd.DataFrame, truth: pd.DataFrame | None, box, title: str, path: Path,
                 config: QAConfig) -> str:
    """Craters (by source colour) and truth (thin white) over a raster crop ``box`` (None = whole)."""
    image, extent = _read_raster(raster, box, config.overview_px)
    fig, ax = _figure(7, 7)
    ax.imshow(image, cmap="gray", extent=extent, interpolation="nearest")
    if truth is not None:
        _circles(ax, truth, "white", 0.4)
    for source, color in zip(sorted(craters.source.unique()), ("orange", "cyan", "magenta", "lime")):
        _circles(ax, craters[craters.source == source], color, 0.9)
        ax.plot([], [], color=color, label=f"catalog: {source}")
    if truth is not None:
        ax.plot([], [], color="white", lw=0.6, label="truth")
    ax.set(xlim=extent[:2], ylim=extent[2:], xlabel="x east (m)", ylabel="y north (m)", title=title)
    ax.legend(loc="upper right", fontsize=7, facecolor="0.3", labelcolor="white")
    return _save(fig, path, config.dpi)


def plot_sfd(catalog: pd.DataFrame, truth: pd.DataFrame | None, area_km2: float, d_fit_m: float,
             path_sfd: Path, path_r: Path, config: QAConfig) -> dict[str, Any]:
    """Cumulative SFD (with the power-law fit and the real counts) and R-plot PNGs; returns the fit."""
    fit = fit_power_law(catalog.diameter_m, area_km2, d_fit_m)
    series = [("catalog", catalog.diameter_m.to_numpy(), area_km2, "C0")]
    if truth is not None:
        series.append(("truth", truth.diameter_m.to_numpy(), area_km2, "k"))
    refs = sorted(Path(config.reference_counts).glob("*.scc")) if Path(config.reference_counts).is_dir() else []
    fig, ax = _figure(6.5, 5)
    for name, d, area, color in series:
        ax.loglog(*cumulative_sfd(d, area), drawstyle="steps-post", color=color, label=name)
    for i, ref in enumerate(refs):
        ref_area, ref_d_km = read_scc(ref)
        ax.loglog(*cumulative_sfd(ref_d_km * 1000.0, ref_area), lw=0.8, alpha=0.6, color=f"C{(i % 8) + 2}",
                  label=f"real: {ref.stem}")
    d_line = np.geomspace(d_fit_m, catalog.diameter_m.max(), 20)
    ax.loglog(d_line, fit.cumulative(d_line), "r--", label=f"fit: slope {fit.slope:.2f} ± {fit.slope_sigma:.2f}")
    ax.set(xlabel="diameter D (m)", ylabel="N(≥D) per km²", title="cumulative size-frequency distribution")
    ax.legend(fontsize=6, ncol=2)
    _save(fig, path_sfd, config.dpi)

    edges = sqrt2_bins(max(catalog.diameter_m.min(), 0.5), catalog.diameter_m.max() * 1.001)
    fig, ax = _figure(6.5, 4.5)
    for name, d, area, color in series:
        centre, r, err = r_plot(d, area, edges)
        ax.errorbar(centre, r, yerr=err, fmt="o-", ms=3, color=color, label=name)
    ax.set(xscale="log", yscale="log", xlabel="diameter D (m)", ylabel="R (D in km)", title="R-plot")
    ax.legend(fontsize=7)
    _save(fig, path_r, config.dpi)
    return asdict(fit)


def plot_truth(comparison, path_scores: Path, path_errors: Path, config: QAConfig) -> None:
    """P/R/F1 by diameter bin and the position / diameter / depth error histograms."""
    table = comparison.by_diameter
    centre = np.sqrt(table.d_min * table.d_max)
    fig, ax = _figure(6.5, 4)
    for key, style in (("precision", "o-"), ("recall", "s-"), ("f1", "^-")):
        ax.plot(centre, table[key], style, label=key)
    ax.set(xscale="log", ylim=(0, 1.05), xlabel="diameter (m)", title="scores against truth by diameter")
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.legend()
    _save(fig, path_scores, config.dpi)
    errors = comparison.errors
    fig, axes = _figure(12, 3.5, ncols=3)
    for ax, (key, label) in zip(axes, (("position_error_m", "position error (m)"),
                                       ("diameter_error_rel", "diameter error (relative)"),
                                       ("depth_error_m", "depth error (m)"))):
        values = errors[key].to_numpy(float)
        values = values[np.isfinite(values)]
        if len(values):
            ax.hist(values, bins=30, color="C0")
        else:
            ax.text(0.5, 0.5, "no data", ha="center", transform=ax.transAxes)
        ax.set(xlabel=label, ylabel="matches")
    _save(fig, path_errors, config.dpi)


def plot_position_calibration(errors: pd.DataFrame, edges_m: np.ndarray, path: Path, config: QAConfig) -> None:
    """Normalised centre error rms (per-axis error / sigma_xy_m; 1 = honest sigmas) by true diameter (m),
    one line per catalogue ``source``; bins with fewer than 5 matches are left out."""
    z2 = (errors.dx_m ** 2 + errors.dy_m ** 2) / (2.0 * errors.sigma_xy_m.astype(float) ** 2)
    table = pd.DataFrame({"source": errors.source, "bin": pd.cut(errors.diameter_m, edges_m, labels=False),
                          "z2": z2}).dropna()
    centre = np.sqrt(edges_m[:-1] * edges_m[1:])
    fig, ax = _figure(6.5, 4)
    for source, group in table.groupby("source"):
        stats = group.groupby("bin").z2.agg(["size", "mean"])
        stats = stats[stats["size"] >= 5]
        ax.plot(centre[stats.index.astype(int)], np.sqrt(stats["mean"]), "o-", label=f"{source} ({len(group)} matches)")
    ax.axhline(1.0, color="k", lw=0.8, ls="--")
    ax.set(xscale="log", ylim=(0, None), xlabel="true diameter (m)", ylabel="rms of centre error / sigma_xy_m",
           title="centre errors against the catalogued sigma")
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.legend()
    _save(fig, path, config.dpi)


def detector_agreement(inputs: SiteInputs, detector: Callable, config: QAConfig) -> pd.DataFrame:
    """Run the CNN and the classical detector separately on a central orbital crop and match them.

    One row per diameter bin: ``n_cnn``, ``n_classical`` and the fraction of each found by the other.
    """
    x0, y0 = (inputs.extent_m[0] + inputs.extent_m[2]) / 2, (inputs.extent_m[1] + inputs.extent_m[3]) / 2
    half = config.agreement_crop_m / 2
    box = (x0 - half, y0 - half, x0 + half, y0 + half)
    with rasterio.open(inputs.orbital_image) as src:
        window = from_bounds(*box, transform=src.transform).round_offsets().round_lengths()
        image, transform, res, crs = src.read(1, window=window), src.window_transform(window), src.res[0], src.crs
        crop_bounds = window_bounds(window, src.transform)
    dem = read_dem_window(str(inputs.orbital_dem), crop_bounds, image.shape)
    found = {m: detector(image, dem, float(res), sun_azimuth_deg=inputs.sun_azimuth_deg,
                         sun_incidence_deg=inputs.sun_incidence_deg, method=m, transform=transform, crs=crs)
             for m in ("cnn", "classical")}
    circles = {m: f[["x_m", "y_m", "diameter_m"]].to_numpy(float) for m, f in found.items()}
    result = match_detections(circles["cnn"], np.ones(len(circles["cnn"])), circles["classical"],
                              MatchConfig(floor_px=1.5 * float(res)))
    edges = sqrt2_bins(2 * float(res), max(4 * float(res), *(c[:, 2].max() for c in circles.values() if len(c))))
    b_cnn = np.digitize(circles["cnn"][:, 2], edges) - 1
    b_cls = np.digitize(circles["classical"][:, 2], edges) - 1
    rows = []
    for b in range(len(edges) - 1):
        n_cnn, n_cls = int((b_cnn == b).sum()), int((b_cls == b).sum())
        rows.append({"d_min_m": edges[b], "d_max_m": edges[b + 1], "n_cnn": n_cnn, "n_classical": n_cls,
                     "cnn_found_by_classical": result.det_tp[b_cnn == b].mean() if n_cnn else np.nan,
                     "classical_found_by_cnn": result.truth_matched[b_cls == b].mean() if n_cls else np.nan})
    return pd.DataFrame(rows)


def plot_agreement(table: pd.DataFrame, path: Path, config: QAConfig) -> str:
    """Counts and mutual match fractions of the two detectors by diameter."""
    centre = np.sqrt(table.d_min_m * table.d_max_m)
    fig, (a, b) = _figure(11, 3.8, ncols=2)
    a.step(centre, table.n_cnn, where="mid", label="CNN")
    a.step(centre, table.n_classical, where="mid", label="classical")
    a.set(xscale="log", xlabel="diameter (m)", ylabel="detections", title="detections per bin")
    b.plot(centre, table.cnn_found_by_classical, "o-", label="CNN craters found by classical")
    b.plot(centre, table.classical_found_by_cnn, "s-", label="classical craters found by CNN")
    b.set(xscale="log", ylim=(0, 1.05), xlabel="diameter (m)", title="detector agreement")
    a.legend(), b.legend(fontsize=8)
    for ax in (a, b):
        ax.xaxis.set_minor_formatter(NullFormatter())
    return _save(fig, path, config.dpi)


def plot_coverage_and_tiles(inputs: SiteInputs, ortho_dir: Path, manifest: dict, path_cov: Path, path_tiles: Path,
                            config: QAConfig) -> float:
    """Ortho coverage over the site with the catalog tile grid, and crater counts per tile; returns the
    covered fraction of the site."""
    image, extent = _read_raster(inputs.orbital_image, None, config.overview_px // 2)
    fig, ax = _figure(6, 6)
    ax.imshow(image, cmap="gray", extent=extent)
    fraction = 0.0
    if has_ortho(ortho_dir):
        cov, cov_extent = _read_raster(ortho_dir / COVERAGE_TIF, None, config.overview_px // 2)
        ax.imshow(np.ma.masked_where(~(cov > 0), cov), cmap="Reds", vmin=0, vmax=1, alpha=0.45, extent=cov_extent)
        pixel_area = (cov_extent[1] - cov_extent[0]) * (cov_extent[3] - cov_extent[2]) / cov.size
        site_area = (extent[1] - extent[0]) * (extent[3] - extent[2])
        fraction = float(np.nansum(cov > 0) * pixel_area / site_area)
    for tile in manifest["tiles"]:
        x0, y0, x1, y1 = tile["bounds_m"]
        ax.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], "c-", lw=0.8)
    ax.set(xlim=extent[:2], ylim=extent[2:], xlabel="x east (m)", ylabel="y north (m)",
           title=f"ortho coverage (red, {100 * fraction:.1f}% of site) and catalog tiles")
    _save(fig, path_cov, config.dpi)

    fig, ax = _figure(6, 6)
    counts = [t["n_craters"] for t in manifest["tiles"]]
    norm, cmap = Normalize(0, max(counts) or 1), matplotlib.colormaps["viridis"]
    for tile in manifest["tiles"]:
        x0, y0, x1, y1 = tile["bounds_m"]
        ax.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, color=cmap(norm(tile["n_craters"]))))
        ax.text((x0 + x1) / 2, (y0 + y1) / 2, f"{tile['tile_id']}\n{tile['n_craters']} craters", ha="center",
                va="center", fontsize=8, bbox={"facecolor": "white", "alpha": 0.8, "edgecolor": "none"})
    e = inputs.extent_m
    ax.plot([e[0], e[2], e[2], e[0], e[0]], [e[1], e[1], e[3], e[3], e[1]], "r--", lw=1.2, label="mapped area")
    ax.legend(loc="lower right", fontsize=8)
    bounds = manifest["bounds_m"]
    ax.set(xlim=(bounds[0], bounds[2]), ylim=(bounds[1], bounds[3]), aspect="equal", xlabel="x east (m)",
           ylabel="y north (m)", title="craters per catalog tile")
    _save(fig, path_tiles, config.dpi)
    return fraction


def _html(site: str, numbers: dict[str, Any], figures: list[tuple[str, str]],
          tables: list[tuple[str, pd.DataFrame]]) -> str:
    rows = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(_fmt(v))}</td></tr>" for k, v in numbers.items())
    figs = "".join(f'<figure><img src="{html.escape(src)}" alt="{html.escape(cap)}"><figcaption>{html.escape(cap)}'
                   f"</figcaption></figure>" for cap, src in figures)
    tabs = "".join(f"<h2>{html.escape(t)}</h2>{df.to_html(index=False, float_format=lambda v: f'{v:.3g}', na_rep='-')}"
                   for t, df in tables)
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>LunarNav QA: {html.escape(site)}</title>"
            "<style>body{font-family:sans-serif;margin:2em;max-width:1300px}img{max-width:100%}"
            "figure{display:inline-block;vertical-align:top;margin:0.5em;max-width:620px}"
            "table{border-collapse:collapse}td,th{border:1px solid #ccc;padding:2px 8px;text-align:left}</style>"
            f"</head><body><h1>Crater catalog QA: site {html.escape(site)}</h1><h2>Numbers</h2><table>{rows}</table>"
            f"<h2>Figures</h2>{figs}{tabs}</body></html>")


def _fmt(value: Any) -> str:
    return f"{value:.4g}" if isinstance(value, float) else str(value)


def write_report(build_dir: Path, out_dir: Path, detector: Callable, config: QAConfig) -> dict[str, Any]:
    """Compute every figure and number of the report into ``out_dir``; returns the numbers."""
    inputs = load_site_inputs(build_dir / "site")
    catalog_dir, ortho_dir = build_dir / "catalog", build_dir / "ortho"
    manifest = json.loads((catalog_dir / "manifest.json").read_text(encoding="utf-8"))
    craters = read_catalog(catalog_dir)
    if craters.empty:
        raise ValueError(f"{catalog_dir}: catalog is empty, nothing to report")
    truth = pd.read_parquet(inputs.truth_craters) if inputs.truth_craters else None
    with rasterio.open(inputs.orbital_image) as src:
        res = float(src.res[0])
    e = inputs.extent_m
    area_km2 = (e[2] - e[0]) * (e[3] - e[1]) / 1e6
    numbers: dict[str, Any] = {"craters": len(craters), "tiles": len(manifest["tiles"]), "site area km²": area_km2,
                               "orbital resolution m/px": res, "craters with depth": int(craters.depth_m.notna().sum())}
    numbers.update({f"craters from {k}": int(v) for k, v in craters.source.value_counts().items()})
    figures = [("catalog over the orbital map", plot_overlay(inputs.orbital_image, craters, truth, None,
                                                               "orbital map", out_dir / "overlay_orbital.png", config))]
    centre = ((e[0] + e[2]) / 2, (e[1] + e[3]) / 2)
    half = config.crop_m / 2
    crop = (centre[0] - half, centre[1] - half, centre[0] + half, centre[1] + half)
    figures.append((f"orbital crop {config.crop_m:.0f} m", plot_overlay(
        inputs.orbital_image, craters, truth, crop, "orbital crop", out_dir / "overlay_orbital_crop.png", config)))
    if has_ortho(ortho_dir):
        figures.append((f"descent ortho crop {config.crop_m:.0f} m", plot_overlay(
            ortho_dir / ORTHO_TIF, craters, truth, crop, "descent ortho crop", out_dir / "overlay_ortho_crop.png",
            config)))
    d_fit = max(rollover_diameter(craters.diameter_m), config.fit_min_diameter_px * res)
    fit = plot_sfd(craters, truth, area_km2, d_fit, out_dir / "sfd.png", out_dir / "rplot.png", config)
    figures += [("cumulative SFD with power-law fit and real counts", "sfd.png"), ("R-plot", "rplot.png")]
    numbers.update({"SFD fit slope": fit["slope"], "SFD fit slope 1σ": fit["slope_sigma"], "SFD fit D_min m": d_fit})
    tables = []
    if truth is not None:
        edges = sqrt2_bins(config.min_diameter_px * res, max(craters.diameter_m.max(), truth.diameter_m.max()) * 1.001)
        comparison = compare_to_truth(craters, truth, config.min_diameter_px * res, edges,
                                      MatchConfig(floor_px=1.5 * res))
        plot_truth(comparison, out_dir / "scores.png", out_dir / "errors.png", config)
        figures += [("precision / recall / F1 by diameter", "scores.png"), ("match errors", "errors.png")]
        numbers.update({f"truth {k}": v for k, v in comparison.scores.items()})
        numbers["median position error m"] = float(comparison.errors.position_error_m.median())
        numbers["median |diameter error| rel"] = float(comparison.errors.diameter_error_rel.abs().median())
        numbers["median |depth error| m"] = float(comparison.errors.depth_error_m.abs().median())
        tables.append(("scores by diameter (against truth)", comparison.by_diameter))
        calibration = calibration_by_source(comparison.errors)
        plot_position_calibration(comparison.errors, edges, out_dir / "sigma_calibration.png", config)
        figures.append(("centre error / sigma_xy_m by diameter and source", "sigma_calibration.png"))
        numbers.update({f"position error / sigma_xy rms ({r.source})": r["normalised rms"]
                        for _, r in calibration.iterrows()})
        tables.append(("centre errors against sigma_xy_m by source (normalised rms 1 = honest sigmas)", calibration))
    try:
        agreement = detector_agreement(inputs, detector, config)
    except ValueError as exc:  # e.g. no CNN weights yet: report it instead of failing the whole QA
        log.warning("detector agreement unavailable: %s", exc)
        numbers["CNN vs classical agreement"] = f"unavailable: {exc}"
    else:
        figures.append(("CNN vs classical on the central orbital crop",
                        plot_agreement(agreement, out_dir / "agreement.png", config)))
        tables.append(("CNN vs classical agreement", agreement))
    numbers["ortho coverage fraction"] = plot_coverage_and_tiles(inputs, ortho_dir, manifest, out_dir / "coverage.png",
                                                                 out_dir / "tiles.png", config)
    figures += [("ortho coverage and tile grid", "coverage.png"), ("craters per tile", "tiles.png")]
    write_text_atomic(out_dir / "index.html", _html(build_dir.name, numbers, figures, tables))
    write_text_atomic(out_dir / "numbers.json", json.dumps(numbers, indent=1, default=float))
    return numbers


def build_qa_report(site_name: str | Path, build_root: str | Path = BUILD_ROOT,
                    detector: str | Callable = DEFAULT_DETECTOR, config: QAConfig = QAConfig()) -> Path:
    """Write (or keep, when up to date) the QA report of a built site; returns ``build/NAME/qa/index.html``.

    Raises :class:`pipelines.stages.StageError` naming the ``qa`` stage when it fails (for instance when
    the site has not been built: run ``make map`` first).
    """
    build_dir = site_build_dir(load_map_config(site_name).site.name, build_root)

    def qa(ctx: StageContext) -> dict[str, Any]:
        return write_report(build_dir, ctx.out_dir, resolve_detector(detector), config)

    params = {"qa": asdict(config), "detector": detector_name(detector)}
    run_stage(Stage("qa", qa, deps=("site", "ortho", "catalog"), params=params, code=("pipelines.qa", "catalog.db")),
              build_dir)
    return build_dir / "qa" / "index.html"


def main(argv: list[str] | None = None) -> int:
    """CLI entry point: prints the report path; errors print one line (exit 2 bad input, 1 failed stage)."""
    parser = argparse.ArgumentParser(prog="python -m pipelines.qa", description=__doc__.splitlines()[0])
    parser.add_argument("--site", default="demo", help="site name under pipelines/sites/ or a .toml path")
    parser.add_argument("--build-root", default=str(BUILD_ROOT), help="build folder (default: build)")
    args = parser.parse_args(argv)
    configure_logging()
    return run_job(lambda: print(build_qa_report(args.site, args.build_root)))


if __name__ == "__main__":
    sys.exit(main())
