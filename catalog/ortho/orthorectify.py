"""Ortho-rectification of the registered frames onto a map grid and per-pixel weighted blending.

Each output pixel takes its height from the refined DEM, projects into every frame that sees it, and
blends the samples with weight (ground sample distance)^-gsd_power x border feather, so the lowest,
most nadir frame dominates and seams are feathered.  Frames are sampled from the image-pyramid level
closest to the output spacing (no aliasing from the 0.08 m/px low frames).
"""
from __future__ import annotations

import logging
from pathlib import Path

import cv2
import numpy as np
from scipy.ndimage import map_coordinates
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


def orthorectify(frames: dict[str, Path], poses: dict[str, FramePose], intr: Intrinsics, dem: np.ndarray,
                 dem_grid: Grid, grid: Grid, cfg: MosaicConfig) -> tuple[np.ndarray, np.ndarray]:
    """Blend the frames onto ``grid``: (ortho float32 radiance with NaN outside, best GSD per pixel in m)."""
    acc = np.zeros(grid.shape, np.float32)
    wsum = np.zeros(grid.shape, np.float32)
    best = np.full(grid.shape, np.inf, np.float32)
    z_mean = float(np.nanmean(dem))
    ref_gsd = min((p.C[2] - z_mean) / intr.fx for p in poses.values())
    for name in tqdm(sorted(poses, key=lambda n: -poses[n].C[2]), desc="ortho-rectify", leave=False):
        pose = poses[name]
        poly = ground_footprint(pose, intr, z_mean)
        c0 = max(int(np.floor((poly[:, 0].min() - grid.x_west) / grid.res_m)) - 8, 0)
        c1 = min(int(np.ceil((poly[:, 0].max() - grid.x_west) / grid.res_m)) + 8, grid.shape[1])
        r0 = max(int(np.floor((grid.y_north - poly[:, 1].max()) / grid.res_m)) - 8, 0)
        r1 = min(int(np.ceil((grid.y_north - poly[:, 1].min()) / grid.res_m)) + 8, grid.shape[0])
        if c1 <= c0 or r1 <= r0:
            continue
        gsd_nadir = (pose.C[2] - z_mean) / intr.fx
        level = int(np.clip(np.floor(np.log2(grid.res_m / gsd_nadir)), 0, 6))
        img = _level_image(read_frame(frames[name]), level)
        scale = 2.0 ** level
        for rs in range(r0, r1, 512):
            rows = slice(rs, min(rs + 512, r1))
            x, y = grid.centres(rows, slice(c0, c1))
            zc = (dem_grid.y_north - y) / dem_grid.res_m - 0.5
            zr = (x - dem_grid.x_west) / dem_grid.res_m - 0.5
            z = map_coordinates(dem, [zc.ravel(), zr.ravel()], order=1, mode="nearest").reshape(x.shape)
            uv, depth = pose.project(intr.K, np.column_stack([x.ravel(), y.ravel(), z.ravel()]))
            u, v = uv[:, 0].reshape(x.shape), uv[:, 1].reshape(x.shape)
            border = np.minimum(np.minimum(u, intr.width - 1 - u), np.minimum(v, intr.height - 1 - v))
            feather = np.clip(border / cfg.feather_px, 0.0, 1.0)
            feather = feather * feather * (3 - 2 * feather)
            gsd = (depth.reshape(x.shape) / intr.fx).astype(np.float32)
            ok = (feather > 0) & (gsd > 0)
            if not ok.any():
                continue
            sample = cv2.remap(img, ((u + 0.5) / scale - 0.5).astype(np.float32),
                               ((v + 0.5) / scale - 0.5).astype(np.float32), cv2.INTER_LINEAR,
                               borderMode=cv2.BORDER_REPLICATE)
            w = np.where(ok, feather * (np.maximum(gsd, 1e-6) / ref_gsd) ** -cfg.gsd_power, 0.0)
            acc[rows, c0:c1] += (w * sample).astype(np.float32)
            wsum[rows, c0:c1] += w.astype(np.float32)
            best[rows, c0:c1] = np.where(ok, np.minimum(best[rows, c0:c1], gsd), best[rows, c0:c1])
    with np.errstate(invalid="ignore", divide="ignore"):
        ortho = np.where(wsum > 0, acc / wsum, np.nan).astype(np.float32)
    log.info("ortho-mosaic: %.1f%% of the grid covered", 100 * float(np.isfinite(ortho).mean()))
    return ortho, best
