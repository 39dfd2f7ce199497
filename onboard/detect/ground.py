"""Robust local ground model of a rover-frame point cloud.

The cloud is binned into coarse cells; each cell gets a robust height (a quantile of its points).
Around every cell a plane is fitted by Gaussian-weighted least squares to the neighbouring cell heights,
iteratively re-weighted so that cells far below the plane (crater interiors) or far above it (rims,
boulders) stop pulling it. Plane slopes are ridge-regularised towards level and the rover's own cell is
anchored at z = 0 (the rover frame is levelled with its origin on the ground), which keeps the model on the
surrounding plain when a crater fills most of the view.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from onboard.detect.smoothing import gaussian_smooth


@dataclass(frozen=True)
class GroundConfig:
    """Parameters of the local ground model (metres unless stated).

    cell_m: coarse cell size.
    quantile: height quantile of the points in a cell used as its height (0.5 = median).
    window_sigma_m: sigma of the Gaussian window of each local plane fit.
    min_support: minimum Gaussian-weighted cell count for a local plane; weaker cells take the nearest fit.
    slope_ridge: ridge weight pulling plane slopes towards level, per unit of window weight (m^2).
    below_tol_m / above_tol_m: residual scales beyond which cells below / above the plane are down-weighted.
    anchor_weight: weight (in cells) of the pseudo-observation z = 0 at the rover origin.
    n_iterations: re-weighting iterations.
    """

    cell_m: float = 1.0
    quantile: float = 0.5
    window_sigma_m: float = 3.0
    min_support: float = 0.08
    slope_ridge: float = 4.0
    below_tol_m: float = 0.15
    above_tol_m: float = 0.3
    anchor_weight: float = 3.0
    n_iterations: int = 4


@dataclass(frozen=True)
class GroundModel:
    """Ground height on a regular rover-frame grid; ``height_at`` interpolates it bilinearly.

    ``heights[i, j]`` is the ground height (m) at x = x0 + i * cell_m, y = y0 + j * cell_m.
    """

    x0: float
    y0: float
    cell_m: float
    heights: np.ndarray

    def height_at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Ground height (m, rover frame z) at rover-frame positions ``x, y`` (m); clamps outside the grid."""
        nx, ny = self.heights.shape
        i = np.clip((np.asarray(x, float) - self.x0) / self.cell_m, 0.0, nx - 1.0)
        j = np.clip((np.asarray(y, float) - self.y0) / self.cell_m, 0.0, ny - 1.0)
        i0 = np.minimum(i.astype(np.int64), max(nx - 2, 0))
        j0 = np.minimum(j.astype(np.int64), max(ny - 2, 0))
        fi, fj = i - i0, j - j0
        h = self.heights
        i1, j1 = np.minimum(i0 + 1, nx - 1), np.minimum(j0 + 1, ny - 1)
        return ((1 - fi) * ((1 - fj) * h[i0, j0] + fj * h[i0, j1]) + fi * ((1 - fj) * h[i1, j0] + fj * h[i1, j1]))


def _cell_quantiles(idx: np.ndarray, z: np.ndarray, n_cells: int, q: float) -> tuple[np.ndarray, np.ndarray]:
    """Per-cell ``q``-quantile of ``z`` and point count for flat cell indices ``idx``."""
    order = np.lexsort((z, idx))
    idx_s, z_s = idx[order], z[order]
    cells, start, count = np.unique(idx_s, return_index=True, return_counts=True)
    values = np.full(n_cells, np.nan)
    counts = np.zeros(n_cells)
    values[cells] = z_s[start + np.floor(q * (count - 1)).astype(int)]
    counts[cells] = count
    return values, counts


def _local_planes(xc: np.ndarray, yc: np.ndarray, z: np.ndarray, w: np.ndarray,
                  sigma_cells: float, ridge: float) -> tuple[np.ndarray, np.ndarray]:
    """Gaussian-windowed weighted plane fit around every cell; returns (height at cell centre, support)."""
    zf = np.where(w > 0, z, 0.0)
    wz = w * zf
    moments = np.stack([w, w * xc, w * yc, w * xc * xc, w * xc * yc, w * yc * yc, wz, xc * wz, yc * wz], -1)
    s0, sx, sy, sxx, sxy, syy, sz, sxz, syz = np.moveaxis(gaussian_smooth(moments, sigma_cells, truncate=3.0), -1, 0)
    # Moments in coordinates centred on each cell (u = x - xc, v = y - yc).
    su, sv = sx - xc * s0, sy - yc * s0
    suu = sxx - 2 * xc * sx + xc * xc * s0
    svv = syy - 2 * yc * sy + yc * yc * s0
    suv = sxy - xc * sy - yc * sx + xc * yc * s0
    suz, svz = sxz - xc * sz, syz - yc * sz
    reg = ridge * s0
    ok = s0 > 1e-9
    height = np.full(s0.shape, np.nan)
    height[ok] = _plane_offset(s0[ok], su[ok], sv[ok], suu[ok] + reg[ok], suv[ok], svv[ok] + reg[ok],
                               sz[ok], suz[ok], svz[ok])
    return height, s0


def _plane_offset(a00: np.ndarray, a01: np.ndarray, a02: np.ndarray, a11: np.ndarray, a12: np.ndarray,
                  a22: np.ndarray, b0: np.ndarray, b1: np.ndarray, b2: np.ndarray, eps: float = 1e-9) -> np.ndarray:
    """First unknown (the plane's height at the cell) of the symmetric 3 x 3 systems (A + eps I) x = b, one per
    element, by Cramer's rule (the normal equations are ridge-regularised, hence well conditioned)."""
    a00, a11, a22 = a00 + eps, a11 + eps, a22 + eps
    c0 = a11 * a22 - a12 * a12
    det = a00 * c0 - a01 * (a01 * a22 - a12 * a02) + a02 * (a01 * a12 - a11 * a02)
    num = b0 * c0 - a01 * (b1 * a22 - a12 * b2) + a02 * (b1 * a12 - a11 * b2)
    return num / det


def fit_ground(points: np.ndarray, config: GroundConfig = GroundConfig(),
               extent_m: float | None = None) -> GroundModel:
    """Fit the local ground model to rover-frame ``points`` (N, 3; x forward, y left, z up, metres).

    ``extent_m`` limits the grid to |x|, |y| <= extent_m (default: the cloud's bounding box).
    Raises ValueError when ``points`` is not a finite (N, 3) array.
    """
    pts = np.asarray(points, dtype=float)
    if pts.ndim != 2 or pts.shape[1] < 3:
        raise ValueError(f"points: expected an (N, 3) array, got shape {pts.shape}")
    if not np.all(np.isfinite(pts[:, :3])):
        raise ValueError("points: contains NaN or inf; drop invalid returns first")
    c = config.cell_m
    lo = np.minimum(pts[:, :2].min(axis=0), 0.0) if len(pts) else np.zeros(2)
    hi = np.maximum(pts[:, :2].max(axis=0), 0.0) if len(pts) else np.zeros(2)
    if extent_m is not None:
        lo, hi = np.maximum(lo, -extent_m), np.minimum(hi, extent_m)
    x0, y0 = np.floor(lo / c) * c
    nx = int(np.floor((hi[0] - x0) / c)) + 1
    ny = int(np.floor((hi[1] - y0) / c)) + 1
    ii = np.floor((pts[:, 0] - x0) / c).astype(int)
    jj = np.floor((pts[:, 1] - y0) / c).astype(int)
    keep = (ii >= 0) & (ii < nx) & (jj >= 0) & (jj < ny)
    values, counts = _cell_quantiles(ii[keep] * ny + jj[keep], pts[keep, 2], nx * ny, config.quantile)
    values, counts = values.reshape(nx, ny), counts.reshape(nx, ny)
    base_w = np.minimum(counts, 4.0) / 4.0
    io, jo = int(round((0.0 - x0) / c)), int(round((0.0 - y0) / c))
    if 0 <= io < nx and 0 <= jo < ny:   # the rover stands on the ground at the origin
        values[io, jo], base_w[io, jo] = 0.0, config.anchor_weight
    xc = (x0 + c * np.arange(nx))[:, None] * np.ones((1, ny))
    yc = (y0 + c * np.arange(ny))[None, :] * np.ones((nx, 1))
    sigma_cells = config.window_sigma_m / c
    w = base_w.copy()
    height = np.zeros((nx, ny))
    for _ in range(config.n_iterations):
        height, support = _local_planes(xc, yc, values, w, sigma_cells, config.slope_ridge)
        resid = np.where(base_w > 0, values - np.nan_to_num(height), 0.0)
        below = np.clip(-resid / config.below_tol_m - 1.0, 0.0, None)
        above = np.clip(resid / config.above_tol_m - 1.0, 0.0, None)
        w = base_w / (1.0 + below ** 2 + above ** 2)
        if 0 <= io < nx and 0 <= jo < ny:
            w[io, jo] = config.anchor_weight
    weak = ~(support > config.min_support) | ~np.isfinite(height)
    if weak.all():
        height = np.zeros((nx, ny))
    elif weak.any():
        nearest = ndimage.distance_transform_edt(weak, return_distances=False, return_indices=True)
        height = height[tuple(nearest)]
    return GroundModel(x0=float(x0), y0=float(y0), cell_m=c, heights=height)
