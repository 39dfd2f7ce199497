"""Model-based crater depths: a parametric crater profile, blurred by the DTM's point-spread function, fitted to the DTM.

A rim-to-floor reading on a DTM whose effective resolution is comparable to the crater underestimates the depth
(the smoothing fills the bowl and lowers the crest). Here the DTM heights around each crater are fitted, by least
squares, with a forward model of what the DTM would show:

    z(x, y) = c0 + cx u + cy v + h E(rho) + d B(rho),   each radial basis blurred by a Gaussian of sigma s_tot

with ``rho = r / (k R)`` (R the detection's radius, k a diameter scale), ``B = -(1 - rho^2)`` inside the rim (a
parabolic bowl of depth d), ``E = 1`` inside and ``rho^-3`` outside (a rim of height h with its ejecta) and a plane
for the local slope. The blur combines the DTM's point-spread function (sigma ``psf_sigma_px``, raster pixels) with
an intrinsic diffusive rounding of the crater (sigma ``kappa`` radii, which degraded craters have):
``s_tot^2 = (psf / (k R))^2 + kappa^2``. The reported depth is the crest-to-floor relief of the fitted profile
rounded by ``kappa`` only, i.e. with the DTM's blur removed.

Given (k, kappa) the model is linear in (c0, cx, cy, h, d), so those are solved in closed form for all craters at
once (batched normal equations) and (k, kappa) are searched on a grid (variable projection); the depth sigma comes
from the linear covariance, inflated for the spatially correlated DTM noise, plus a model-error fraction.

2-D Gaussian blurs of radial profiles are 1-D integrals with a Bessel kernel; they are tabulated once
(:func:`blur_tables`). When the DTM's PSF is not given it is estimated from the craters themselves: fitted with no
PSF, each crater's total blur (pixels) is the PSF plus its own rounding, so the lower envelope (a low quantile over
the well-measured craters) is the PSF.

Pixel units throughout: positions and diameters in raster pixels (row 0 = north), heights in the raster's units.
"""
from __future__ import annotations

import functools
import logging
from dataclasses import dataclass, replace

import cv2
import numpy as np
from scipy.special import i0e

LOG = logging.getLogger(__name__)

#: profile tables: rho in [0, _RHO_MAX] (radii), blur sigma in [0, _S_MAX] (radii)
_RHO_MAX, _N_RHO = 2.5, 251
_S_MAX, _N_S = 1.5, 61
#: the ejecta of the rim basis is cut at this radius (the plane absorbs the rest)
_EJECTA_MAX = 4.0
#: heights are fitted in float64; chunks of craters bound the working memory
_CHUNK = 2048


@dataclass(frozen=True)
class DepthFitConfig:
    """Parameters of the model-based depth fit (pixels of the DTM raster, radii of the crater).

    psf_sigma_px: Gaussian sigma of the DTM's effective point-spread function, raster pixels; None = estimate it
        from the craters (lower envelope of their total blur, see ``psf_quantile``). A NAC-like DTM posted every
        p pixels with ~1.2 posts of smoothing has sigma ~ 1.3 p (box, smoothing and resampling in quadrature).
    psf_quantile / psf_min_craters / psf_max_craters: quantile of the per-crater total blur taken as the PSF (0.12;
        on sim tuning seeds 10-15 0.10 / 0.12 / 0.14 gave DTM depth biases -10 / -3 / +1 % and, combined with
        shadow depths, median errors 0.170 / 0.166 / 0.167),
        over at least 30 well-measured craters (fewer: ``psf_default_px``), from all craters (None; an int caps
        them by an even subsample: the former cap of 400 made the estimate depend on which craters the detector
        reported, and so the depths: on the 2,110 held-out sim craters that two CNN weights both match, 13.6 % and
        15.1 % median DTM-run depth error with the cap, 13.3 % and 13.4 % without; tuning seeds 10-15 14.5 ->
        13.6 %, 100-102 12.9 -> 13.2 %; round 9, docs/benchmarks/depth.md);
        well measured = covariance depth sigma below ``psf_max_sigma`` (0.1) of the depth.
    psf_default_px: PSF used when it can be neither given nor estimated (0: depths then include the DTM's blur,
        like a rim-to-floor reading).
    grid_size / extent: the DTM is sampled on a grid_size^2 square grid spanning +-extent radii (17, 1.4; 1.2 /
        1.4 / 1.7 were tried on sim tuning seeds 0-29: median error 0.253 / 0.255 / 0.278, bias -12 / -9 / -4 %).
    scales: diameter scales k searched (0.6-1.2, refined between grid points: diffusion moves the crest of a
        degraded crater outwards, so the fitted bowl radius is up to ~1.6x smaller than the crest radius).
    roundings: intrinsic rim roundings kappa searched, radii (0-0.5; the PSF estimate uses 0-1.2).
    min_diameter_px: craters smaller than this are not fitted (4).
    sigma_inflation: factor on the covariance sigma for residuals correlated over several samples (3.5;
        calibrated on sim tuning seeds 0-29 so that ~68 % of the errors fall within 1 sigma).
    model_sigma_fraction: relative model error added in quadrature (0.2; calibrated likewise).
    max_sigma_fraction: fits with a depth sigma above this fraction of the depth are rejected (1.0).
    """

    psf_sigma_px: float | None = None
    psf_quantile: float = 0.12
    psf_min_craters: int = 30
    psf_max_craters: int | None = None
    psf_max_sigma: float = 0.1
    psf_default_px: float = 0.0
    grid_size: int = 17
    extent: float = 1.4
    scales: tuple[float, ...] = (0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2)
    roundings: tuple[float, ...] = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5)
    min_diameter_px: float = 4.0
    sigma_inflation: float = 3.5
    model_sigma_fraction: float = 0.2
    max_sigma_fraction: float = 1.0


@dataclass(frozen=True)
class DepthFit:
    """Per-crater fit results, arrays of shape (k,); NaN (and ok False) where not fitted.

    depth / sigma_depth / rim_height: height units of the DTM; diameter_px: fitted crest diameter (k * D);
    rounding: intrinsic rounding kappa (radii); rms: residual RMS (height units); psf_sigma_px: the PSF used.
    """

    depth: np.ndarray
    sigma_depth: np.ndarray
    rim_height: np.ndarray
    diameter_px: np.ndarray
    rounding: np.ndarray
    rms: np.ndarray
    ok: np.ndarray
    psf_sigma_px: float


def _radial_blur_matrix(rho: np.ndarray, src: np.ndarray, sigma: float) -> np.ndarray:
    """Weights W with (W @ f(src)) = the 2-D isotropic Gaussian blur (sigma, radii) of the radial profile f at rho."""
    step = src[1] - src[0]
    if sigma <= 0.0:
        return np.eye(src.size)[np.clip(np.rint(rho / step - 0.5).astype(int), 0, src.size - 1)]
    r, rp = rho[:, None], src[None, :]
    # G * f (r) = int f(r') r' / s^2 exp(-(r^2 + r'^2) / 2 s^2) I0(r r' / s^2) dr'
    w = rp / sigma ** 2 * np.exp(-(r - rp) ** 2 / (2.0 * sigma ** 2)) * i0e(r * rp / sigma ** 2) * step
    return w


@functools.lru_cache(maxsize=1)
def blur_tables() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(s, rho, E, B)``: the rim and bowl bases blurred by Gaussians of sigma ``s`` (radii), tables (n_s, n_rho)."""
    s = np.linspace(0.0, _S_MAX, _N_S)
    rho = np.linspace(0.0, _RHO_MAX, _N_RHO)
    tables_e, tables_b = np.empty((_N_S, _N_RHO)), np.empty((_N_S, _N_RHO))
    for i, sigma in enumerate(s):
        step = float(np.clip(sigma / 5.0, 0.002, 0.01))
        src = (np.arange(0.0, _RHO_MAX + 5.0 * sigma + step, step) + 0.5 * step)  # midpoints
        rim = np.where(src <= 1.0, 1.0, np.clip(src, 1.0, None) ** -3.0 * (src <= _EJECTA_MAX))
        bowl = np.where(src <= 1.0, -(1.0 - src ** 2), 0.0)
        w = _radial_blur_matrix(rho, src, sigma)
        tables_e[i], tables_b[i] = w @ rim, w @ bowl
    return s, rho, tables_e, tables_b


def _lookup(s: np.ndarray, rho: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear look-up of the blurred bases at blur ``s`` (broadcast against ``rho``), radii."""
    s_grid, rho_grid, tab_e, tab_b = blur_tables()
    fs = np.clip(np.broadcast_to(s, rho.shape) / (s_grid[1] - s_grid[0]), 0.0, _N_S - 1.000001)
    fr = np.clip(rho / (rho_grid[1] - rho_grid[0]), 0.0, _N_RHO - 1.000001)
    i, j = fs.astype(int), fr.astype(int)
    a, b = fs - i, fr - j
    out = []
    for tab in (tab_e, tab_b):
        flat = tab.ravel()
        k = i * _N_RHO + j
        out.append((1 - a) * ((1 - b) * flat[k] + b * flat[k + 1])
                   + a * ((1 - b) * flat[k + _N_RHO] + b * flat[k + _N_RHO + 1]))
    return out[0], out[1]


def _relief(h: np.ndarray, d: np.ndarray, rounding: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Crest-to-floor relief of ``h E + d B`` rounded by ``rounding`` (radii), and its gradient in (h, d)."""
    rho = np.linspace(0.0, 1.5, 76)[None, :]
    e, b = _lookup(np.asarray(rounding, float)[:, None], np.broadcast_to(rho, (len(h), rho.size)))
    profile = h[:, None] * e + d[:, None] * b
    top, low = np.argmax(profile, axis=1), np.argmin(profile, axis=1)
    rows = np.arange(len(h))
    grad_h, grad_d = e[rows, top] - e[rows, low], b[rows, top] - b[rows, low]
    return profile[rows, top] - profile[rows, low], grad_h, grad_d


def _sample(height: np.ndarray, circles: np.ndarray, config: DepthFitConfig,
            x_scale: np.ndarray | None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Heights (k, n) on each crater's square grid, and the grid offsets u, v (n,) in radii (v north)."""
    g = np.linspace(-config.extent, config.extent, config.grid_size)
    u, v = (a.ravel() for a in np.meshgrid(g, -g))  # v: +north = row up
    radius = circles[:, 2:3] / 2.0
    xs = np.ones((len(circles), 1)) if x_scale is None else np.interp(circles[:, 1], np.arange(x_scale.size),
                                                                       x_scale)[:, None]
    cols = circles[:, 0:1] + radius * u[None, :] / xs
    rows = circles[:, 1:2] - radius * v[None, :]
    z = cv2.remap(height, cols.astype(np.float32), rows.astype(np.float32), cv2.INTER_LINEAR,
                  borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
    return z.astype(np.float64), u, v


def _bases_on_rho(rho: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Blurred rim and bowl tables interpolated to the radii ``rho`` (n,) for every tabulated blur: (n_s, n) each."""
    _, rho_grid, tab_e, tab_b = blur_tables()
    return (np.stack([np.interp(rho, rho_grid, row) for row in tab_e]),
            np.stack([np.interp(rho, rho_grid, row) for row in tab_b]))


def _blend_rows(tables: tuple[np.ndarray, np.ndarray], s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rows of (n_s, n) tables interpolated linearly at blur ``s`` (k,): (k, n) each."""
    s_grid = blur_tables()[0]
    f = np.clip(s / (s_grid[1] - s_grid[0]), 0.0, _N_S - 1.000001)
    i = f.astype(int)
    a = (f - i)[:, None]
    return tuple((1.0 - a) * t[i] + a * t[i + 1] for t in tables)


def _remove_plane(z: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Heights less their mean and tilt. On the symmetric sample grid 1, u and v are orthogonal to each other and
    (by symmetry) to every radial basis, so the plane separates from the crater exactly."""
    zc = z - z.mean(axis=1, keepdims=True)
    return zc - np.outer(zc @ u / (u @ u), u) - np.outer(zc @ v / (v @ v), v)


def _linear_fit(z: np.ndarray, e: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares rim and bowl amplitudes (h, d) of plane-free heights ``z`` given the blurred bases ``e``, ``b``
    (k, n): coefficients (k, 2), normal matrices (k, 2, 2) and residual sums of squares (k,)."""
    e = e - e.mean(axis=1, keepdims=True)
    b = b - b.mean(axis=1, keepdims=True)
    ee, eb, bb = (np.einsum("kn,kn->k", p, q) for p, q in ((e, e), (e, b), (b, b)))
    ez, bz = np.einsum("kn,kn->k", e, z), np.einsum("kn,kn->k", b, z)
    normal = np.stack([np.stack([ee, eb], -1), np.stack([eb, bb], -1)], -2) + 1e-12 * np.eye(2)
    det = normal[:, 0, 0] * normal[:, 1, 1] - normal[:, 0, 1] ** 2
    h = (normal[:, 1, 1] * ez - normal[:, 0, 1] * bz) / det
    d = (normal[:, 0, 0] * bz - normal[:, 0, 1] * ez) / det
    rss = np.maximum(np.einsum("kn,kn->k", z, z) - h * ez - d * bz, 0.0)
    return np.stack([h, d], -1), normal, rss


def _total_blur(psf: float, scale: np.ndarray, radius: np.ndarray, rounding: np.ndarray) -> np.ndarray:
    """Blur sigma in fitted radii: the PSF (pixels) and the intrinsic rounding (radii) in quadrature."""
    return np.sqrt((psf / (scale * radius)) ** 2 + rounding ** 2)


def _vertex(grid: np.ndarray, rss: np.ndarray, best: np.ndarray) -> np.ndarray:
    """Parabolic refinement of the grid minimum ``best`` (index per crater) of ``rss`` (n_grid, k) on ``grid``."""
    i = np.clip(best, 1, len(grid) - 2)
    cols = np.arange(rss.shape[1])
    left, mid, right = rss[i - 1, cols], rss[i, cols], rss[i + 1, cols]
    denom = left - 2.0 * mid + right
    with np.errstate(invalid="ignore", divide="ignore"):
        offset = np.where(denom > 0, 0.5 * (left - right) / denom, 0.0)
    interior = (best > 0) & (best < len(grid) - 1)
    step = grid[1] - grid[0] if len(grid) > 1 else 0.0
    return grid[best] + np.where(interior, np.clip(offset, -0.5, 0.5), 0.0) * step


def _solve(z: np.ndarray, u: np.ndarray, v: np.ndarray, radius: np.ndarray, psf: float, scales: tuple[float, ...],
           roundings: tuple[float, ...]) -> dict[str, np.ndarray]:
    """Best (k, kappa) per crater: grid search on the residual sum of squares, then a parabolic step on each axis."""
    n_crater = z.shape[0]
    scale_grid, round_grid = np.asarray(scales, float), np.asarray(roundings, float)
    rss = np.empty((scale_grid.size, round_grid.size, n_crater))
    r = np.hypot(u, v)
    for i, scale in enumerate(scale_grid):
        tables = _bases_on_rho(r / scale)
        for j, kappa in enumerate(round_grid):
            e, b = _blend_rows(tables, _total_blur(psf, scale, radius, kappa))
            rss[i, j] = _linear_fit(z, e, b)[2]
    flat = rss.reshape(-1, n_crater).argmin(axis=0)
    bi, bj = np.unravel_index(flat, rss.shape[:2])
    cols = np.arange(n_crater)
    scale = _vertex(scale_grid, rss[:, bj, cols], bi)
    rounding = np.maximum(_vertex(round_grid, rss[bi, :, cols].T, bj), 0.0)
    e, b = _lookup(_total_blur(psf, scale, radius, rounding)[:, None], r[None, :] / scale[:, None])
    beta, normal, final = _linear_fit(z, e, b)
    return {"beta": beta, "normal": normal, "rss": final, "scale": scale, "rounding": rounding}


def _fit_chunk(z: np.ndarray, u: np.ndarray, v: np.ndarray, radius: np.ndarray, psf: float,
               config: DepthFitConfig, roundings: tuple[float, ...]) -> dict[str, np.ndarray]:
    """Fit one chunk of craters (rows of ``z`` without NaN) and derive depth, sigma and RMS."""
    n = z.shape[1]
    best = _solve(_remove_plane(z, u, v), u, v, radius[:, 0], psf, config.scales, roundings)
    variance = best["rss"] / (n - 5)  # mean, tilt (2), rim and bowl
    cov = np.linalg.inv(best["normal"]) * variance[:, None, None]
    h, d = best["beta"][:, 0], best["beta"][:, 1]
    depth, grad_h, grad_d = _relief(h, d, best["rounding"])
    var_depth = grad_h ** 2 * cov[:, 0, 0] + 2 * grad_h * grad_d * cov[:, 0, 1] + grad_d ** 2 * cov[:, 1, 1]
    return {"depth": depth, "h": h, "rounding": best["rounding"], "scale": best["scale"],
            "sigma_cov": np.sqrt(np.maximum(var_depth, 0.0)), "rms": np.sqrt(variance)}


def _fit_all(height: np.ndarray, circles: np.ndarray, psf: float, config: DepthFitConfig,
             roundings: tuple[float, ...], x_scale: np.ndarray | None) -> dict[str, np.ndarray]:
    """:func:`_fit_chunk` over all fittable craters; NaN rows elsewhere."""
    k = len(circles)
    keys = ("depth", "h", "rounding", "scale", "sigma_cov", "rms")
    out = {key: np.full(k, np.nan) for key in keys}
    for start in range(0, k, _CHUNK):
        part = circles[start:start + _CHUNK]
        z, u, v = _sample(height, part, config, x_scale)
        usable = np.isfinite(z).all(axis=1) & (part[:, 2] >= config.min_diameter_px)
        if not usable.any():
            continue
        fitted = _fit_chunk(z[usable], u, v, part[usable, 2:3] / 2.0, psf, config, roundings)
        index = start + np.flatnonzero(usable)
        for key in keys:
            out[key][index] = fitted[key]
    return out


def estimate_psf_sigma(height: np.ndarray, circles: np.ndarray, config: DepthFitConfig = DepthFitConfig(),
                       x_scale: np.ndarray | None = None) -> float | None:
    """Effective Gaussian PSF sigma (pixels) of a DTM from the craters on it, or None with too few usable craters.

    Each crater is fitted with no PSF and a free rounding (0-1.2 radii); its total blur in pixels is
    ``rounding * k * R``. Fresh craters are nearly sharp, so the ``config.psf_quantile`` quantile of the total blur
    over the well-measured craters (``config.psf_max_sigma``) is the DTM's own blur.
    """
    circles = np.asarray(circles, float).reshape(-1, 3)
    if config.psf_max_craters is not None:
        circles = circles[::max(1, len(circles) // config.psf_max_craters)]
    coarse = replace(config, scales=tuple(np.round(np.arange(0.6, 1.16, 0.1), 2)),
                     roundings=tuple(np.round(np.arange(0.0, 1.21, 0.1), 2)))
    fit = _fit_all(np.asarray(height, np.float32), circles, 0.0, coarse, coarse.roundings, x_scale)
    good = np.isfinite(fit["depth"]) & (fit["depth"] > 0) & (fit["sigma_cov"] < config.psf_max_sigma * fit["depth"])
    if good.sum() < config.psf_min_craters:
        return None
    blur_px = fit["rounding"][good] * fit["scale"][good] * circles[good, 2] / 2.0
    return float(np.quantile(blur_px, config.psf_quantile))


def fit_depths(height: np.ndarray, circles: np.ndarray, config: DepthFitConfig = DepthFitConfig(),
               x_scale: np.ndarray | None = None, psf_circles: np.ndarray | None = None) -> DepthFit:
    """Model-based depths of craters ``circles`` (k, 3: col, row, diameter; raster pixels) on a DTM ``height``.

    ``height``: float raster (NaN = no data), heights in any unit (results in the same unit). ``x_scale``: pixel
    width / height per row for anisotropic (equirectangular) grids. A crater is fitted when its whole sample grid
    is valid and it spans ``config.min_diameter_px``; ``ok`` marks fits with a positive depth and a sigma within
    ``config.max_sigma_fraction`` of it. ``psf_circles``: the craters the PSF is estimated from when the config gives
    none (None, or too few of them to estimate it: ``circles``).
    """
    circles = np.asarray(circles, float).reshape(-1, 3)
    if np.ndim(height) != 2:
        raise ValueError(f"height: expected a 2-D DTM raster, got shape {np.shape(height)}")
    height = np.asarray(height, np.float32)
    psf = config.psf_sigma_px
    if psf is None:
        estimated = None
        if psf_circles is not None:  # the given subset first, all the craters when it has too few
            subset = np.asarray(psf_circles, float).reshape(-1, 3)
            estimated = estimate_psf_sigma(height, subset, config, x_scale) if len(subset) else None
        if estimated is None and len(circles):
            estimated = estimate_psf_sigma(height, circles, config, x_scale)
        psf = config.psf_default_px if estimated is None else estimated
        LOG.info("DTM PSF sigma %.2f px (%s)", psf, "estimated from the craters" if estimated is not None
                 else "default: too few craters to estimate it")
    fit = _fit_all(height, circles, float(psf), config, config.roundings, x_scale)
    depth = fit["depth"]
    sigma = np.hypot(config.sigma_inflation * fit["sigma_cov"], config.model_sigma_fraction * depth)
    with np.errstate(invalid="ignore"):
        ok = np.isfinite(depth) & (depth > 0) & (sigma <= config.max_sigma_fraction * depth)
    kept = {key: np.where(ok, value, np.nan) for key, value in
            (("depth", depth), ("sigma_depth", sigma), ("rim_height", fit["h"]),
             ("diameter_px", fit["scale"] * circles[:, 2]), ("rounding", fit["rounding"]), ("rms", fit["rms"]))}
    return DepthFit(**kept, ok=ok, psf_sigma_px=float(psf))
