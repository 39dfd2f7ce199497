"""Rim fitting on radial profiles of a height field.

For each crater guess ``(col, row, D0)`` the height is sampled along ``n_rays`` rays on the
pyramid level where the crater spans a few dozen pixels; the rim on each ray is the
(sub-sample) maximum within ``[r_inner, r_outer] * D0/2``; a robust algebraic circle fit to the
rim points gives the centre and diameter; depth is rim crest minus floor. Pixels may be
anisotropic (``x_scale`` = pixel width / pixel height per row, for equirectangular DEMs); all
outputs are in level-0 pixels along a column, so the diameter is metric x resolution.
"""
from __future__ import annotations

import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import cv2
import numpy as np

from catalog.detect.scale_space import pyramid

_REMAP_ROWS = 32000
#: fewest craters per worker thread of :func:`fit_image_rims` (smaller shares are not worth a thread)
_MIN_CHUNK = 256


@dataclass(frozen=True)
class RimConfig:
    """Radial-profile rim fit parameters.

    n_rays / n_samples: rays per crater and samples per ray (32 / 40), sampled out to r_outer.
    r_inner / r_outer: rim search window of the first fit, fraction of the guessed radius (0.5 / 1.6).
    refine_inner / refine_outer: narrower window of the later fits, around the previous fit (0.75 / 1.3).
    floor_radius: the floor is the radial profile's minimum within this fraction of the radius (0.3).
    level_radius_px: the sampling pyramid level is the coarsest where the radius spans >= this (16).
    min_valid_fraction: rays with an interior maximum needed to accept a fit (0.4).
    max_shift: largest accepted centre shift and relative radius change versus the guess (0.5).
    iterations: fits, each re-centred on the previous one (2).
    """

    n_rays: int = 32
    n_samples: int = 40
    r_inner: float = 0.5
    r_outer: float = 1.6
    refine_inner: float = 0.75
    refine_outer: float = 1.3
    floor_radius: float = 0.3
    level_radius_px: float = 16.0
    min_valid_fraction: float = 0.4
    max_shift: float = 0.5
    iterations: int = 2


@dataclass(frozen=True)
class RimFit:
    """Per-crater fit results, arrays of shape (k,), level-0 pixels and height units.

    ok: fit accepted. valid_fraction: share of rays with a rim maximum. residual_px: RMS rim
    distance from the circle. rim_height / floor_height / depth: height units of the input.
    sigma_depth: spread of the rim heights, a conservative single-sample height noise (the floor is one
    sample of the same surface).
    """

    col: np.ndarray
    row: np.ndarray
    diameter_px: np.ndarray
    rim_height: np.ndarray
    floor_height: np.ndarray
    depth: np.ndarray
    valid_fraction: np.ndarray
    residual_px: np.ndarray
    sigma_centre_px: np.ndarray
    sigma_diameter_px: np.ndarray
    sigma_depth: np.ndarray
    ok: np.ndarray


def _sample_profiles(levels: list[np.ndarray], circles: np.ndarray, config: RimConfig,
                     x_scale: np.ndarray | None, remove_tilt: bool = True) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Profiles (k, n_rays, n_samples), the ray radii (k, n_samples) and pixel size (k,), level-0 px; the
    regional tilt is removed from height profiles (``remove_tilt``)."""
    k = circles.shape[0]
    theta = np.linspace(0.0, 2.0 * np.pi, config.n_rays, endpoint=False)
    frac = np.linspace(0.0, config.r_outer, config.n_samples)
    radius = circles[:, 2] / 2.0
    level = np.clip(np.floor(np.log2(np.maximum(radius, 1e-6) / config.level_radius_px)), 0, len(levels) - 1)
    level = level.astype(int)
    xs = np.ones(k) if x_scale is None else np.interp(circles[:, 1], np.arange(x_scale.size), x_scale)
    profiles = np.full((k, config.n_rays, config.n_samples), np.nan, np.float32)
    for lv in np.unique(level):
        idx = np.flatnonzero(level == lv)
        scale = 2.0 ** lv
        rho = radius[idx, None, None] * frac[None, None, :]
        # (centre + rho cos / x_scale) / scale and (centre - rho sin) / scale, in place (one temporary each)
        cols = rho * np.cos(theta)[None, :, None]
        if x_scale is not None:
            cols /= xs[idx, None, None]
        cols += circles[idx, 0, None, None]
        cols /= scale
        rows = rho * np.sin(theta)[None, :, None]
        np.subtract(circles[idx, 1, None, None], rows, out=rows)
        rows /= scale
        # cv2.remap maps must stay below 32767 rows: one row per ray, in chunks
        map_x = cols.reshape(-1, config.n_samples).astype(np.float32)
        map_y = rows.reshape(-1, config.n_samples).astype(np.float32)
        sampled = np.concatenate([
            cv2.remap(levels[lv], map_x[i:i + _REMAP_ROWS], map_y[i:i + _REMAP_ROWS], cv2.INTER_LINEAR,
                      borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)
            for i in range(0, map_x.shape[0], _REMAP_ROWS)])
        profiles[idx] = sampled.reshape(idx.size, config.n_rays, config.n_samples)
    return (_remove_tilt(profiles, theta) if remove_tilt else profiles), radius[:, None] * frac[None, :], 2.0 ** level


def _remove_tilt(profiles: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """Subtract the regional slope (first angular harmonic at each radius) so rims are not biased uphill."""
    c = np.cos(theta).astype(np.float32)[None, :, None]
    s = np.sin(theta).astype(np.float32)[None, :, None]
    with np.errstate(invalid="ignore"):
        a = np.nanmean(profiles * c, axis=1, keepdims=True) * 2.0
        b = np.nanmean(profiles * s, axis=1, keepdims=True) * 2.0
        # one plane per crater: least-squares fit of the harmonic amplitudes against the sample index
        index = np.arange(profiles.shape[2], dtype=np.float32)[None, None, :]
        ga = np.nansum(a * index, axis=2, keepdims=True) / np.sum(index ** 2)
        gb = np.nansum(b * index, axis=2, keepdims=True) / np.sum(index ** 2)
    return profiles - (ga * c + gb * s) * index


def _circle_fit(x: np.ndarray, y: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Weighted algebraic (Kasa) circle fits, batched over the first axis: centre x, y and radius."""
    a = np.stack([x, y, np.ones_like(x)], axis=-1) * w[..., None]
    b = (x ** 2 + y ** 2) * w
    ata = np.einsum("kni,knj->kij", a, a) + 1e-9 * np.eye(3)
    atb = np.einsum("kni,kn->ki", a, b)
    sol = np.linalg.solve(ata, atb[..., None])[..., 0]
    cx, cy = sol[:, 0] / 2.0, sol[:, 1] / 2.0
    return cx, cy, np.sqrt(np.clip(sol[:, 2] + cx ** 2 + cy ** 2, 0.0, None))


def _fit_once(levels: list[np.ndarray], circles: np.ndarray, config: RimConfig,
              x_scale: np.ndarray | None, window_frac: tuple[float, float]) -> RimFit:
    """One rim fit around each circle, rim searched in ``window_frac`` x the guessed radius."""
    with warnings.catch_warnings():  # rays entirely off the raster give all-NaN slices: handled below
        warnings.simplefilter("ignore", RuntimeWarning)
        return _fit_once_unguarded(levels, circles, config, x_scale, window_frac)


def _ray_peaks(profiles: np.ndarray, rho: np.ndarray, radius0: np.ndarray, window_frac: tuple[float, float]
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per ray, the sub-sample radius (level-0 px) and value of the profile maximum in ``window_frac`` x the
    guessed radius, and whether it is an interior maximum of the window (k, n_rays each)."""
    n_samples = profiles.shape[2]
    frac = rho / radius0[:, None]
    window = (frac >= window_frac[0]) & (frac <= window_frac[1])
    masked = np.where(window[:, None, :] & np.isfinite(profiles), profiles, -np.inf)
    peak = np.argmax(masked, axis=2)
    first, last = np.argmax(window, axis=1), window.shape[1] - 1 - np.argmax(window[:, ::-1], axis=1)
    interior = (peak > first[:, None]) & (peak < last[:, None])
    # parabolic sub-sample refinement of the maximum
    ip = np.clip(peak, 1, n_samples - 2)
    take = lambda off: np.take_along_axis(profiles, (ip + off)[..., None], axis=2)[..., 0]  # noqa: E731
    left, mid, right = take(-1), take(0), take(1)
    denom = left - 2.0 * mid + right
    with np.errstate(invalid="ignore", divide="ignore"):
        offset = np.where(denom < 0, 0.5 * (left - right) / denom, 0.0)
    offset = np.clip(np.nan_to_num(offset), -0.5, 0.5)
    step = rho[:, 1] - rho[:, 0]
    return (ip + offset) * step[:, None], mid, interior & np.isfinite(mid)


def _robust_circle(rim_r: np.ndarray, valid: np.ndarray, n_rays: int
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Circle through per-ray rim radii (fit, drop outliers, refit): centre offsets (col, row px), radius,
    inlier weights (k, n_rays) and RMS residual."""
    theta = np.linspace(0.0, 2.0 * np.pi, n_rays, endpoint=False)
    x, y = rim_r * np.cos(theta), -rim_r * np.sin(theta)  # column / row offsets in ground pixels
    w = valid.astype(float)
    for _ in range(2):  # fit, drop outliers, refit
        cx, cy, r = _circle_fit(x, y, w)
        resid = np.hypot(x - cx[:, None], y - cy[:, None]) - r[:, None]
        mad = np.nanmedian(np.where(valid, np.abs(resid), np.nan), axis=1) * 1.4826
        w = (valid & (np.abs(resid) <= np.maximum(2.5 * mad, 0.1 * r)[:, None])).astype(float)
    n_used = w.sum(axis=1)
    residual = np.sqrt((w * resid ** 2).sum(axis=1) / np.maximum(n_used, 1.0))
    return cx, cy, r, w, residual


def _fit_once_unguarded(levels: list[np.ndarray], circles: np.ndarray, config: RimConfig,
                        x_scale: np.ndarray | None, window_frac: tuple[float, float]) -> RimFit:
    profiles, rho, pixel = _sample_profiles(levels, circles, config, x_scale)
    radius0 = circles[:, 2] / 2.0
    frac = rho / radius0[:, None]
    rim_r, mid, valid = _ray_peaks(profiles, rho, radius0, window_frac)
    cx, cy, r, w, residual = _robust_circle(rim_r, valid, config.n_rays)
    n_used = w.sum(axis=1)
    rim_heights = np.where(w > 0, mid, np.nan)
    with np.errstate(all="ignore"):
        rim_height = np.nanmedian(rim_heights, axis=1)
        # floor: lowest point of the ray-averaged (radial) profile within floor_radius
        radial = np.nanmean(profiles, axis=1)
        floor_height = np.nanmin(np.where(frac <= config.floor_radius, radial, np.nan), axis=1)
        rim_spread = np.nanstd(rim_heights, axis=1)
    depth = rim_height - floor_height
    step = rho[:, 1] - rho[:, 0]
    quant = step * pixel / np.sqrt(12.0)
    sigma_r = np.hypot(residual, quant)
    xs = 1.0 if x_scale is None else np.interp(circles[:, 1], np.arange(x_scale.size), x_scale)
    valid_fraction = valid.mean(axis=1)
    shift = np.hypot(cx, cy)
    ok = ((valid_fraction >= config.min_valid_fraction) & (shift <= config.max_shift * radius0)
          & (np.abs(r / radius0 - 1.0) <= config.max_shift) & (depth > 0) & np.isfinite(depth) & (n_used >= 5))
    return RimFit(col=circles[:, 0] + cx / xs, row=circles[:, 1] + cy, diameter_px=2.0 * r,
                  rim_height=rim_height, floor_height=floor_height, depth=depth, valid_fraction=valid_fraction,
                  residual_px=residual, sigma_centre_px=sigma_r * np.sqrt(2.0 / np.maximum(n_used, 1.0)),
                  sigma_diameter_px=2.0 * sigma_r / np.sqrt(np.maximum(n_used, 1.0)),
                  sigma_depth=rim_spread, ok=ok)


def fit_rims(height: np.ndarray | list[np.ndarray], circles: np.ndarray, config: RimConfig = RimConfig(),
             x_scale: np.ndarray | None = None) -> RimFit:
    """Fit rims around guesses ``circles`` (k, 3: col, row, diameter, level-0 px) on ``height``.

    ``height`` is a float raster (NaN = no data) or its pyramid from :func:`scale_space.pyramid`.
    Each iteration re-centres on the previous fit; a fit is ``ok`` only if every iteration was.
    """
    levels = height if isinstance(height, list) else pyramid(height, 12)
    current = np.asarray(circles, float).reshape(-1, 3).copy()
    ok = np.ones(current.shape[0], bool)
    fit = None
    for iteration in range(config.iterations):
        window = (config.r_inner, config.r_outer) if iteration == 0 else (config.refine_inner, config.refine_outer)
        fit = _fit_once(levels, current, config, x_scale, window)
        ok &= fit.ok
        good = fit.ok
        current[good] = np.column_stack([fit.col, fit.row, fit.diameter_px])[good]
    assert fit is not None
    return RimFit(**{**fit.__dict__, "ok": ok})


@dataclass(frozen=True)
class ImageRimConfig:
    """Rim fit in a nadir orbital image, from the shading across the crest.

    A rim crest is level, so it is as bright as the level ground around the crater (``flat_annulus``, in
    radii; median of the ring): along a ray through the sun-facing rim the sun-averted or shadowed inner
    wall (darker) gives way to the sun-facing outer flank (brighter), along a ray through the far rim the
    lit inner wall (brighter) to the averted outer flank (darker). So on every ray g = (I - I_level) *
    sign(cos(ray - sun)) rises through zero at the crest (a cast shadow's tip is a fall). On rounded rims
    the steepest rise of g lies inside the crest, and under the image blur and the bright fresh interiors
    the zero crossing lies outside it: each ray's crest is taken midway between the two (on sim tuning
    seeds 10-15: median diameter bias -5 % for the steepest rise alone, +3.5 % for the crossing alone,
    -0.5 % for the midpoint). Rays within ``max_sun_angle_deg`` of the sun axis (either way) carry the
    rim; the others are ignored.

    rim: ray sampling (32 rays out to 1.6 radii) and ``iterations`` (2: each re-centred on the last fit).
    window: crest search window, fraction of the guessed radius (0.75, 1.3).
    smooth_sigma_px: Gaussian smoothing of the image (px) before sampling (0.5).
    flat_annulus: ring (radii) whose median brightness is the level-surface brightness (1.45, 1.6).
    max_sun_angle_deg: see above (70).
    min_valid_fraction: share of the sun-axis rays with a crossing needed (0.3).
    max_residual: largest accepted RMS rim residual, fraction of the radius (0.12).
    max_change: largest accepted centre shift and relative diameter change per iteration (0.2).
    min_contrast: smallest accepted median swing of g along the sun-axis rays in the window, in units of the
        image median (0.1; rejects fits to texture or noise: a flat image with 2 % noise swings ~0.05).
    (Thresholds chosen on sim tuning seeds 10-15 against the visible truth.)
    """

    rim: RimConfig = field(default_factory=lambda: RimConfig(r_inner=0.75, r_outer=1.6, iterations=2))
    window: tuple[float, float] = (0.75, 1.3)
    smooth_sigma_px: float = 0.5
    flat_annulus: tuple[float, float] = (1.45, 1.6)
    max_sun_angle_deg: float = 70.0
    min_valid_fraction: float = 0.3
    max_residual: float = 0.12
    max_change: float = 0.2
    min_contrast: float = 0.1


def _crest_radii(g: np.ndarray, rho: np.ndarray, radius0: np.ndarray, window_frac: tuple[float, float]
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Per ray the crest radius (level-0 px): midway between the steepest rise of ``g`` (k, n_rays,
    n_samples) in the window and the upward zero crossing nearest to it; and whether there is a crossing."""
    frac = rho / radius0[:, None]
    window = (frac[:, :-1] >= window_frac[0]) & (frac[:, 1:] <= window_frac[1])      # (k, n_samples - 1)
    rise = np.diff(g, axis=2)
    rise[~(window[:, None, :] & np.isfinite(rise))] = -np.inf
    steepest = np.argmax(rise, axis=2).astype(np.int16)
    up = (g[..., :-1] <= 0) & (g[..., 1:] > 0) & window[:, None, :]
    # the upward crossing nearest to the steepest rise (ties: the inner one); int16 is plenty for sample indices
    distance = np.abs(np.arange(up.shape[2], dtype=np.int16)[None, None, :] - steepest[..., None])
    distance[~up] = np.iinfo(np.int16).max
    j = np.argmin(distance, axis=2)
    found = np.take_along_axis(up, j[..., None], axis=2)[..., 0]
    g0 = np.take_along_axis(g, j[..., None], axis=2)[..., 0]
    g1 = np.take_along_axis(g, (j + 1)[..., None], axis=2)[..., 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        t = np.where(found, g0 / (g0 - g1), 0.0)
    step = rho[:, 1] - rho[:, 0]
    return 0.5 * (j + np.clip(t, 0.0, 1.0) + steepest + 0.5) * step[:, None], found


def fit_image_rims(image: np.ndarray | list[np.ndarray], circles: np.ndarray, sun_azimuth_deg: float,
                   config: ImageRimConfig = ImageRimConfig(), workers: int = 1) -> RimFit:
    """Fit rims around guesses ``circles`` (k, 3: col, row, diameter px) in a nadir ``image`` (any numeric
    dtype, row 0 = north) lit from ``sun_azimuth_deg`` (clockwise from north, towards the sun); ``image`` may
    instead be the pyramid of :func:`image_levels`. Each iteration starts from the last accepted fit; ``ok``
    marks craters with an accepted fit in any iteration (their circle is the last accepted one; the others
    keep the guess). Depth fields of the result are NaN.

    ``workers``: threads that fit contiguous shares of the craters (NumPy and OpenCV release the GIL); every
    crater is fitted on its own, so the result does not depend on it. Call it from one thread at a time: the
    warning filters it sets for its workers are process-wide.
    """
    levels = image if isinstance(image, list) else image_levels(image, config)
    current = np.asarray(circles, float).reshape(-1, 3)
    chunks = np.array_split(np.arange(len(current)), max(1, min(int(workers), len(current) // _MIN_CHUNK)))
    with warnings.catch_warnings():  # rays entirely off the raster give all-NaN slices: handled in the fit
        warnings.simplefilter("ignore", RuntimeWarning)
        if len(chunks) == 1:
            return _fit_image_rims_serial(levels, current, sun_azimuth_deg, config)
        with ThreadPoolExecutor(max_workers=len(chunks)) as pool:
            fits = list(pool.map(lambda idx: _fit_image_rims_serial(levels, current[idx], sun_azimuth_deg, config),
                                 chunks))
    return RimFit(**{name: np.concatenate([getattr(f, name) for f in fits]) for name in RimFit.__dataclass_fields__})


def _fit_image_rims_serial(levels: list[np.ndarray], circles: np.ndarray, sun_azimuth_deg: float,
                           config: ImageRimConfig) -> RimFit:
    """:func:`fit_image_rims` on the pyramid ``levels`` in this thread (warnings already silenced)."""
    current = circles.copy()
    ok = np.zeros(len(current), bool)
    sigma_centre = np.full(len(current), np.nan)
    sigma_diameter = np.full(len(current), np.nan)
    fit = None
    for _ in range(config.rim.iterations):
        fit = _fit_image_once(levels, current, sun_azimuth_deg, config)
        good = fit.ok
        current[good] = np.column_stack([fit.col, fit.row, fit.diameter_px])[good]
        sigma_centre[good], sigma_diameter[good] = fit.sigma_centre_px[good], fit.sigma_diameter_px[good]
        ok |= good
    assert fit is not None
    return RimFit(**{**fit.__dict__, "col": current[:, 0], "row": current[:, 1], "diameter_px": current[:, 2],
                     "sigma_centre_px": sigma_centre, "sigma_diameter_px": sigma_diameter, "ok": ok})


def _fit_image_once(levels: list[np.ndarray], circles: np.ndarray, sun_azimuth_deg: float,
                    config: ImageRimConfig) -> RimFit:
    """One image rim fit around each circle (see :func:`fit_image_rims`; all-NaN slices of rays off the raster
    are handled here, their warnings silenced by the caller)."""
    rim = config.rim
    profiles, rho, pixel = _sample_profiles(levels, circles, rim, None, remove_tilt=False)
    radius0 = circles[:, 2] / 2.0
    frac = np.linspace(0.0, rim.r_outer, rim.n_samples)          # sample radii / guessed radius, every crater
    ring = (frac >= config.flat_annulus[0]) & (frac <= config.flat_annulus[1])
    level = np.nanmedian(profiles[:, :, ring].reshape(len(circles), rim.n_rays * int(ring.sum())), axis=1)
    theta = np.linspace(0.0, 2.0 * np.pi, rim.n_rays, endpoint=False)
    cos_sun = np.cos(theta - np.radians(90.0 - sun_azimuth_deg))   # ray angles: counter-clockwise from east
    g = (profiles - level[:, None, None]) * np.sign(cos_sun)[None, :, None]
    rim_r, valid = _crest_radii(g, rho, radius0, config.window)
    on_axis = np.abs(cos_sun) >= np.cos(np.radians(config.max_sun_angle_deg))
    valid &= on_axis[None, :] & np.isfinite(level)[:, None]
    cx, cy, r, w, residual = _robust_circle(rim_r, valid, rim.n_rays)
    in_window = (frac >= config.window[0]) & (frac <= config.window[1])
    swing = np.nanmax(g[:, :, in_window], axis=2) - np.nanmin(g[:, :, in_window], axis=2)
    contrast = np.nanmedian(np.where(on_axis[None, :], swing, np.nan), axis=1)
    n_used = w.sum(axis=1)
    valid_fraction = valid.sum(axis=1) / max(int(on_axis.sum()), 1)
    step = rho[:, 1] - rho[:, 0]
    sigma_r = np.hypot(residual, step * pixel / np.sqrt(12.0))
    ok = ((valid_fraction >= config.min_valid_fraction) & (residual <= config.max_residual * radius0)
          & (np.hypot(cx, cy) <= config.max_change * 2.0 * radius0) & (np.abs(r / radius0 - 1.0) <= config.max_change)
          & (contrast >= config.min_contrast) & (n_used >= 5) & np.isfinite(r))
    nan = np.full(len(circles), np.nan)
    return RimFit(col=circles[:, 0] + cx, row=circles[:, 1] + cy, diameter_px=2.0 * r, rim_height=nan,
                  floor_height=nan, depth=nan, valid_fraction=valid_fraction, residual_px=residual,
                  sigma_centre_px=sigma_r * np.sqrt(2.0 / np.maximum(n_used, 1.0)),
                  sigma_diameter_px=2.0 * sigma_r / np.sqrt(np.maximum(n_used, 1.0)), sigma_depth=nan, ok=ok)


def image_levels(image: np.ndarray, config: ImageRimConfig = ImageRimConfig()) -> list[np.ndarray]:
    """Pyramid of the smoothed image relative to its median (float32), as :func:`fit_image_rims` samples it."""
    img = np.asarray(image, np.float32)
    img = img / np.float32(max(float(np.median(img[::4, ::4])), 1e-6))    # a 1/16 sample is enough for the median
    return pyramid(cv2.GaussianBlur(img, (0, 0), config.smooth_sigma_px), 12)
