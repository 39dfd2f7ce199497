"""Shadow lengths of given craters, measured in the image along the sun direction.

For each crater circle the image is sampled on a line through the centre along the sun direction,
from just outside the sun-side rim to the anti-sun rim. At low sun the sun-side inner wall is in
shadow from the rim crest onwards, so the shadow is the dark run that starts at the sun-side rim;
"dark" is relative to the crater's own surroundings (a ring outside the rim), so albedo and
regional brightness changes do not matter. A crater whose line shows no dark run starting at the
sun-side rim gets length 0 (a measured absence: the bowl is too shallow to cast or show a shadow;
``ShadowLengthConfig.zero_without_run``). Unreliable lengths are NaN: a run reaching the far rim
(the floor is hidden: only a lower bound), a line leaving the image, a run or a crater too small in
pixels. All craters are sampled at once (one ``cv2.remap``).

Pixel frame: row 0 = north, sun direction from :func:`shading.sun_direction_px`. Lengths in pixels.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from catalog.detect.shading import sun_direction_px


@dataclass(frozen=True)
class ShadowLengthConfig:
    """Shadow-length measurement parameters (lengths in pixels, positions in crater radii).

    dark_fraction: a sample is shadow when darker than this fraction of the surroundings (0.5).
    surround_radius: radius of the reference ring, crater radii (1.4).
    surround_samples: samples on the reference ring (24).
    samples_per_diameter: samples along the line across one diameter (80).
    start_window: the run must start within this distance inside (and up to half of it outside)
        the sun-side rim, crater radii (0.45; allows for diameter and centre errors and for rounded crests,
        whose dark run starts below the crest: on sim tuning seeds 10-15, 0.3 -> 0.45 measured 7 % more
        craters at the same median depth error).
    far_rim_limit: runs reaching this far past the centre (crater radii) touch the far rim and are
        rejected (0.9).
    min_length_px / min_diameter_px: smallest run and crater measured (1.5 / 8).
    length_gain: true / thresholded length (1.0): the threshold halfway to full shadow cuts the
        penumbra in its middle.
    zero_without_run: craters (of at least ``min_diameter_px``, line and surroundings inside the image) whose
        line has no dark sample within ``start_window`` of the sun-side rim get length 0 instead of NaN (True;
        :func:`catalog.detect.measure.shadow_depths` turns that into an upper bound on the depth, no depth).
    """

    dark_fraction: float = 0.5
    surround_radius: float = 1.4
    surround_samples: int = 24
    samples_per_diameter: int = 80
    start_window: float = 0.45
    far_rim_limit: float = 0.9
    min_length_px: float = 1.5
    min_diameter_px: float = 8.0
    length_gain: float = 1.0
    zero_without_run: bool = True


def _remap(image: np.ndarray, cols: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Bilinear samples of a float32 ``image`` at float pixel positions; NaN outside the image."""
    return cv2.remap(image, cols.astype(np.float32), rows.astype(np.float32), cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=np.nan)


def measure_shadow_lengths(image: np.ndarray, circles: np.ndarray, sun_azimuth_deg: float,
                           config: ShadowLengthConfig = ShadowLengthConfig()) -> np.ndarray:
    """Shadow length (pixels, along the sun direction from the sun-side rim) of each circle.

    ``image``: radiance, any numeric dtype, row 0 = north. ``circles``: ``(k, 3)`` of
    ``col, row, diameter`` in pixels. ``sun_azimuth_deg``: clockwise from north, towards the sun.
    Returns ``(k,)`` lengths: 0 where the sun-side rim shows no dark run (with ``config.zero_without_run``),
    NaN where no reliable length was found.
    """
    circles = np.asarray(circles, float).reshape(-1, 3)
    if circles.shape[0] == 0:
        return np.zeros(0)
    if np.ndim(image) != 2:
        raise ValueError(f"image: expected a 2-D raster, got shape {np.shape(image)}")
    img = np.asarray(image, np.float32)
    col, row, radius = circles[:, 0:1], circles[:, 1:2], circles[:, 2:3] / 2.0
    s = sun_direction_px(sun_azimuth_deg)
    # reference brightness: median of a ring outside the rim
    angle = np.linspace(0.0, 2.0 * np.pi, config.surround_samples, endpoint=False)
    ring = _remap(img, col + config.surround_radius * radius * np.cos(angle),
                  row + config.surround_radius * radius * np.sin(angle))
    with np.errstate(all="ignore"):
        reference = np.nanmedian(np.where(ring > 0, ring, np.nan), axis=1)
    # the line from outside the sun-side rim (t = 1 + w/2) to beyond the far rim (t = -1), t in radii
    start_t = 1.0 + 0.5 * config.start_window
    n = int(round(config.samples_per_diameter * (start_t + 1.0) / 2.0)) + 1
    t = np.linspace(start_t, -1.0, n)
    step_t = (start_t + 1.0) / (n - 1)
    line = _remap(img, col + radius * t * s[0], row + radius * t * s[1])
    with np.errstate(invalid="ignore"):
        dark = line < config.dark_fraction * reference[:, None]
    first = np.argmax(dark, axis=1)
    has_dark = dark[np.arange(len(first)), first]
    after = np.arange(n)[None, :] >= first[:, None]
    lit_after = after & ~dark
    end = np.where(lit_after.any(axis=1), np.argmax(lit_after, axis=1), n)  # first lit sample past the run
    t_first, t_end = t[first], start_t - (end - 0.5) * step_t
    length = (np.minimum(t_first, 1.0) - t_end) * radius[:, 0] * config.length_gain
    valid = np.isfinite(reference) & np.isfinite(line).all(axis=1) & (2.0 * radius[:, 0] >= config.min_diameter_px)
    at_rim = has_dark & (t_first >= 1.0 - config.start_window)
    ok = valid & at_rim & (t_end > -config.far_rim_limit) & (length >= config.min_length_px)
    none = valid & ~at_rim if config.zero_without_run else np.zeros_like(ok)
    return np.where(ok, length, np.where(none, 0.0, np.nan))
