"""Run report: JSON statistics, a short Markdown page and the trajectory figure (PNG)."""
from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from catalog.atomic import atomic_path, write_text_atomic  # noqa: E402
from catalog.ortho.cameras import FramePose, Intrinsics  # noqa: E402
from catalog.ortho.orthorectify import ground_footprint  # noqa: E402
from catalog.ortho.rasters import GeoRaster  # noqa: E402


def trajectory_png(path: Path, names: list[str], poses: dict[str, FramePose], intr: Intrinsics,
                   orbital: GeoRaster, z_ground_m: float) -> None:
    """Altitude vs frame and the ground track with frame footprints over the orbital map."""
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 5.5))
    idx = [i for i, n in enumerate(names) if n in poses]
    alt = [poses[names[i]].C[2] - z_ground_m for i in idx]
    ax1.plot(idx, alt, "o-", ms=3)
    missing = [i for i, n in enumerate(names) if n not in poses]
    if missing:
        ax1.plot(missing, np.zeros(len(missing)), "rx", label="not registered")
        ax1.legend()
    ax1.set_xlabel("frame index")
    ax1.set_ylabel("altitude above mean ground (m)")
    ax1.set_title("recovered descent profile")
    ax1.grid(alpha=0.3)
    xmin, ymin, xmax, ymax = orbital.bounds()
    img = orbital.data
    lo, hi = np.nanpercentile(img, [1, 99])
    ax2.imshow(img, cmap="gray", vmin=lo, vmax=hi, extent=(xmin, xmax, ymin, ymax))
    cmap = plt.get_cmap("viridis")
    for k, i in enumerate(idx):
        poly = ground_footprint(poses[names[i]], intr, z_ground_m)
        ax2.plot(*np.vstack([poly, poly[:1]]).T, color=cmap(k / max(len(idx) - 1, 1)), lw=0.6)
    track = np.array([poses[names[i]].C[:2] for i in idx])
    ax2.plot(track[:, 0], track[:, 1], "r.-", ms=4, lw=1, label="camera ground track")
    ax2.set_xlim(xmin, xmax)
    ax2.set_ylim(ymin, ymax)
    ax2.set_xlabel("x east (m)")
    ax2.set_ylabel("y north (m)")
    ax2.set_title("ground track and footprints (high: purple, low: yellow)")
    ax2.legend(loc="lower right")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def _fmt_box(box: list[float] | None) -> str:
    return "-" if box is None else "(" + ", ".join(f"{v:.1f}" for v in box) + ")"


def write_report(out_dir: Path, report: dict) -> None:
    """``report.json`` and a Markdown summary ``report.md`` next to it."""
    write_text_atomic(out_dir / "report.json", json.dumps(report, indent=1))
    frames = report["frames"]
    lines = [
        "# Descent ortho-mosaic report", "",
        f"- frames registered: {report['n_registered']} / {report['n_frames']}"
        + (" (**partial**: " + ", ".join(report["unregistered"]) + ")" if report["partial"] else ""),
        f"- tie-point reprojection RMS: {report['reprojection_rms_px']:.3f} px",
        f"- ground control: {report['n_control_frames']} frames, residual RMS "
        f"{report['control_rms_m']:.3f} m ({report['control_rms_px']:.3f} px)",
        f"- ortho-mosaic: {report['ortho']['res_m']} m/px, {report['ortho']['shape'][1]} x "
        f"{report['ortho']['shape'][0]} px, covered {report['ortho']['covered_m2']:.0f} m^2, footprint "
        f"(xmin, ymin, xmax, ymax) {_fmt_box(report['ortho']['footprint_m'])} m",
        f"- refined DEM: {report['dem']['res_m']} m/px, SfM-corrected on {report['dem']['supported_fraction']:.1%} "
        "of its cells",
        f"- runtime: {report['runtime_s']:.0f} s wall, {report['cpu_s']:.0f} s CPU (all threads)", "",
        "![trajectory](trajectory.png)", "",
        "| frame | registered | altitude (m) | control points | control RMS (m) |",
        "|---|---|---|---|---|",
    ]
    for f in frames:
        alt = f"{f['altitude_m']:.1f}" if f["registered"] else "-"
        rms = f"{f['control_rms_m']:.3f}" if f.get("control_rms_m") is not None else "-"
        lines.append(f"| {f['name']} | {f['registered']} | {alt} | {f.get('n_control', 0)} | {rms} |")
    write_text_atomic(out_dir / "report.md", "\n".join(lines) + "\n")
