"""Figures of the localization benchmark (PNG): error vs distance, and one traverse with its particle clouds."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
from matplotlib.collections import EllipseCollection  # noqa: E402
import numpy as np  # noqa: E402

from pipelines.bench.loc_run import Run  # noqa: E402
from pipelines.bench.loc_world import World  # noqa: E402
from pipelines.figures import save_png  # noqa: E402

_STYLE = {"pf": ("particle filter", "tab:blue"), "gm": ("parametric (GMM)", "tab:orange"),
          "dr": ("dead reckoning", "tab:gray"), "crb": ("posterior CRB (rms)", "k")}


def _band(ax, x: np.ndarray, ys: np.ndarray, key: str) -> None:
    label, color = _STYLE[key]
    ax.plot(x, np.median(ys, axis=0), color=color, label=f"{label} (median)")
    ax.fill_between(x, np.percentile(ys, 5, axis=0), np.percentile(ys, 95, axis=0), color=color, alpha=0.15,
                    linewidth=0)


def error_vs_distance(runs: list[Run], title: str, out: Path) -> None:
    """Position error (median and 5-95 % band over runs) against distance driven, PF / GMM / DR / CRB."""
    x = runs[0].distance_m
    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=120)
    _band(ax, x, np.array([r.dr_err_m for r in runs]), "dr")
    for key in ("gm", "pf"):
        _band(ax, x, np.array([r.tracks[key].err_m for r in runs]), key)
    ax.plot(x, np.median([r.crb_m for r in runs], axis=0), "k--", lw=1, label=_STYLE["crb"][0])
    ax.plot(x, 0.02 * x, ":", color="tab:red", lw=1, label="2 % of distance")
    ax.set_yscale("log")
    ax.set_ylim(0.05, max(10.0, float(np.percentile([r.dr_err_m[-1] for r in runs], 95))))
    ax.set_xlabel("distance driven (m)")
    ax.set_ylabel("position error (m)")
    ax.set_title(f"{title}\n{len(runs)} runs, bands = 5-95 %", fontsize=10)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="upper left", fontsize=8, ncol=2)
    _save(fig, out)


def traverse_with_particles(run: Run, world: World, title: str, out: Path, margin_m: float = 50.0) -> None:
    """Map view around the drive (``margin_m`` beyond it): catalog craters, true / estimated / dead-reckoned paths,
    PF particle snapshots."""
    fig, ax = plt.subplots(figsize=(7.5, 7.5), dpi=120)
    cat = world.catalog
    ax.add_collection(EllipseCollection(cat.diameter, cat.diameter, 0.0, units="xy", offsets=cat.xy,
                                        offset_transform=ax.transData, facecolors="none", edgecolors="0.55", lw=0.6))
    missing = np.setdiff1d(np.arange(len(world.truth)), cat.ids)
    if len(missing):
        ax.scatter(world.truth[missing, 0], world.truth[missing, 1], s=6, c="0.8", marker="x",
                   label="craters missing from catalog")
    for _, pts in run.snapshots:
        ax.scatter(pts[:, 0], pts[:, 1], s=0.3, c="tab:cyan", alpha=0.5)
    ax.scatter([], [], s=12, c="tab:cyan", label="PF particle snapshots")
    ax.plot(*run.truth_xy.T, "k-", lw=1.2, label="truth")
    ax.plot(*run.dr_xy.T, ":", color="tab:gray", lw=1.2, label="dead reckoning")
    for key in ("gm", "pf"):  # estimates while "lost" (dead reckoning from the wide prior) are left out
        tr = run.tracks[key]
        xy = np.where(np.array(tr.tracking)[:, None], np.array(tr.xy), np.nan)
        ax.plot(*xy.T, "-", color=_STYLE[key][1], lw=0.8, label=f"{_STYLE[key][0]} (tracking)")
    first = int(np.argmax(run.tracks["pf"].tracking))
    if first > 0:
        ax.plot(*run.truth_xy[first], "*", color="tab:red", ms=12,
                label=f"PF global fix ({run.distance_m[first]:.0f} m)")
    ax.set_aspect("equal")
    half = world.config.size_m / 2
    lo = np.maximum(run.truth_xy.min(axis=0) - margin_m, -half)
    hi = np.minimum(run.truth_xy.max(axis=0) + margin_m, half)
    side = float((hi - lo).max())
    mid = 0.5 * (lo + hi)
    ax.set_xlim(mid[0] - side / 2, mid[0] + side / 2)
    ax.set_ylim(mid[1] - side / 2, mid[1] + side / 2)
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_title(title)
    ax.legend(loc="lower left", fontsize=8)
    _save(fig, out)


def _save(fig, out: Path) -> None:
    fig.tight_layout()
    save_png(fig, out, dpi=fig.dpi)
