"""Ortho-rectification of the registered frames onto a map grid and per-pixel weighted blending.

Each output pixel takes its height from the refined DEM, projects into every frame that sees it, and
blends the samples with weight (expected ground error)^-gsd_power x border feather.  The expected error
combines the frame's resolution (GSD, no better than the output spacing) with the displacement a height
error causes under an oblique ray, so among frames that resolve the output grid the most nadir one
dominates, otherwise the lowest; seams are feathered.  Frames are sampled from the image-pyramid level
closest to the output spacing (no aliasing from the 0.08 m/px low frames).
"""
from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
from tqdm import tqdm

from catalog.ortho.cameras import FramePose, Intrinsics
from catalog.ortho.config import MosaicConfig
from catalog.ortho.surface import Grid

log = logging.getLogger(__name__)


def read_frame(path: Path) -> np.ndarray:
    """A frame as float32 radiance in [0, 1] (8- or 16-bit greyscale PNG)."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"{path}: cannot read frame image")
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
    scale = 65535.0 if img.dtype == np.uint16 else 255.0
    return img.astype(np.float32) / scale


def ground_footprint(pose: FramePose, intr: Intrinsics, z_m: float, n: int = 16) -> np.ndarray:
    """Image border rays intersected with the plane z = ``z_m``: polygon (M, 2) in map metres."""
    t = np.linspace(0, 1, n)
    w, h = intr.width - 1, intr.height - 1
    u = np.concatenate([t * w, np.full(n, w), (1 - t) * w, np.zeros(n)])
    v = np.concatenate([np.zeros(n), t * h, np.full(n, h), (1 - t) * h])
    rays = np.column_stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)]) @ pose.R
    s = (z_m - pose.C[2]) / rays[:, 2]
    return (pose.C + s[:, None] * rays)[:, :2]


def _level_image(img: np.ndarray, level: int) -> np.ndarray:
    for _ in range(level):
        img = cv2.pyrDown(img)
    return img


def heights_on(grid: Grid, dem: np.ndarray, dem_grid: Grid) -> np.ndarray:
    """The DEM (on ``dem_grid``) bilinearly resampled onto ``grid`` (float32 m)."""
    out = np.empty(grid.shape, np.float32)
    cols = ((grid.x_west + (np.arange(grid.shape[1]) + 0.5) * grid.res_m - dem_grid.x_west) / dem_grid.res_m
            - 0.5).astype(np.float32)
    src = np.ascontiguousarray(dem, np.float32)
    for r0 in range(0, grid.shape[0], 1024):
        r1 = min(r0 + 1024, grid.shape[0])
        rows = ((dem_grid.y_north - (grid.y_north - (np.arange(r0, r1) + 0.5) * grid.res_m)) / dem_grid.res_m
                - 0.5).astype(np.float32)
        mx, my = np.meshgrid(cols, rows)
        out[r0:r1] = cv2.remap(src, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    return out


def _window(pose: FramePose, intr: Intrinsics, grid: Grid, z_m: float, pad: int = 8) -> tuple[slice, slice] | None:
    poly = ground_footprint(pose, intr, z_m)
    c0 = max(int(np.floor((poly[:, 0].min() - grid.x_west) / grid.res_m)) - pad, 0)
    c1 = min(int(np.ceil((poly[:, 0].max() - grid.x_west) / grid.res_m)) + pad, grid.shape[1])
    r0 = max(int(np.floor((grid.y_north - poly[:, 1].max()) / grid.res_m)) - pad, 0)
    r1 = min(int(np.ceil((grid.y_north - poly[:, 1].min()) / grid.res_m)) + pad, grid.shape[0])
    return (slice(r0, r1), slice(c0, c1)) if r1 > r0 and c1 > c0 else None


def _project_window(pose: FramePose, intr: Intrinsics, grid: Grid, rows: slice, cols: slice,
                    z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Pixel (u, v), depth (m) and tan(off-nadir angle of the viewing ray) of the grid cells in a window
    (float32, separable in x and y)."""
    x = (grid.x_west + (np.arange(cols.start, cols.stop) + 0.5) * grid.res_m - pose.C[0]).astype(np.float32)
    y = (grid.y_north - (np.arange(rows.start, rows.stop) + 0.5) * grid.res_m - pose.C[1]).astype(np.float32)
    dz = z - np.float32(pose.C[2])
    R = pose.R.astype(np.float32)
    cam = [R[i, 0] * x[None, :] + R[i, 1] * y[:, None] + R[i, 2] * dz for i in range(3)]
    inv = 1.0 / np.where(np.abs(cam[2]) < 1e-6, np.float32(1e-6), cam[2])
    tan_off_nadir = np.hypot(x[None, :], y[:, None]) / np.maximum(-dz, np.float32(1e-3))
    return (np.float32(intr.fx) * cam[0] * inv + np.float32(intr.cx),
            np.float32(intr.fy) * cam[1] * inv + np.float32(intr.cy), cam[2], tan_off_nadir)


def expected_error_m(gsd_m: np.ndarray, tan_off_nadir: np.ndarray, res_m: float, height_sigma_m: float) -> np.ndarray:
    """Expected ground error (m) of a frame's sample: its resolution (GSD, but never finer than the output
    spacing ``res_m``, which it is resampled to) and the horizontal displacement ``height_sigma_m`` x
    tan(off-nadir angle) that a surface height error causes, added in quadrature."""
    return np.hypot(np.maximum(gsd_m, np.float32(res_m)), np.float32(height_sigma_m) * tan_off_nadir)


def orthorectify(frames: dict[str, Path], poses: dict[str, FramePose], intr: Intrinsics, dem: np.ndarray,
                 dem_grid: Grid, grid: Grid, cfg: MosaicConfig) -> tuple[np.ndarray, np.ndarray]:
    """Blend the frames onto ``grid``: (ortho float32 radiance with NaN outside, best GSD per pixel in m)."""
    acc = np.zeros(grid.shape, np.float32)
    wsum = np.zeros(grid.shape, np.float32)
    best = np.full(grid.shape, np.inf, np.float32)
    z_grid = heights_on(grid, dem, dem_grid)
    z_mean = float(np.nanmean(dem))
    ref_error = max(min((p.C[2] - z_mean) / intr.fx for p in poses.values()), grid.res_m)
    for name in tqdm(sorted(poses, key=lambda n: -poses[n].C[2]), desc="ortho-rectify", leave=False):
        pose = poses[name]
        win = _window(pose, intr, grid, z_mean)
        if win is None:
            continue
        rows, cols = win
        level = int(np.clip(np.floor(np.log2(grid.res_m / ((pose.C[2] - z_mean) / intr.fx))), 0, 6))
        img = _level_image(read_frame(frames[name]), level)
        scale = np.float32(2.0 ** level)
        u, v, depth, tan_off_nadir = _project_window(pose, intr, grid, rows, cols, z_grid[rows, cols])
        border = np.minimum(np.minimum(u, intr.width - 1 - u), np.minimum(v, intr.height - 1 - v))
        feather = np.clip(border / np.float32(cfg.feather_px), 0.0, 1.0)
        feather = feather * feather * (3 - 2 * feather)
        gsd = depth / np.float32(intr.fx)
        ok = (feather > 0) & (gsd > 0)
        if not ok.any():
            continue
        sample = cv2.remap(img, (u + 0.5) / scale - 0.5, (v + 0.5) / scale - 0.5, cv2.INTER_LINEAR,
                           borderMode=cv2.BORDER_REPLICATE)
        error = expected_error_m(gsd, tan_off_nadir, grid.res_m, cfg.height_sigma_m)
        w = np.where(ok, feather * (error / np.float32(ref_error)) ** np.float32(-cfg.gsd_power), 0)
        acc[rows, cols] += w * sample
        wsum[rows, cols] += w
        best[rows, cols] = np.where(ok, np.minimum(best[rows, cols], gsd), best[rows, cols])
    with np.errstate(invalid="ignore", divide="ignore"):
        ortho = np.where(wsum > 0, acc / wsum, np.nan).astype(np.float32)
    log.info("ortho-mosaic: %.1f%% of the grid covered", 100 * float(np.isfinite(ortho).mean()))
    return ortho, best
