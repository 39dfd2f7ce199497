"""Per-detection log-likelihood lookup table over a local window of the crater map.

The measurement model of one detection at map point p with diameter d is a mixture of "explained by a catalog
crater" and clutter (false detections, craters missing from the catalog):

    L(p, d) = clutter + sum_j N2(p; c_j, s^2 I) * P(bin(d) | D_j)

where s^2 = sigma_detection^2 + sigma_catalog^2 and P(bin | D_j) is the probability that a crater of diameter D_j
is detected with a diameter inside the log-spaced bin of d. ``log L`` is tabulated at cell centres for every
diameter bin (the Gaussian sum is separable: one small matrix product per bin), so scoring a detection for a
particle is one array gather (``cv2.remap``) whose cost does not depend on the number of catalog craters; the table
covers only the window around the particles (craters fetched through the map's KD-tree).
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
from scipy.special import ndtr

from onboard.crater_map import CraterMap

_MARGIN_SIGMAS = 4.0  # craters this many sigmas outside the window still contribute to it
_MIN_BIN_PROBABILITY = 1e-3  # below this a crater's term in a diameter bin is < 20 % of the default clutter
_REMAP_MAX_SIDE = 32767  # cv2.remap: source image sides below SHRT_MAX


@dataclass(frozen=True)
class MeasurementConfig:
    """Detection error model and lookup-table layout.

    position_sigma_m: 1-sigma detection position error used when detections carry no 4th column (m).
    catalog_error_sightings: sightings of one crater over which its fixed catalog error does not average out
        (sets the likelihood tempering of ``tempering``).
    sighting_max_exponent: cap on the exponent of one sighting whose catalog crater is known (``sighting_exponents``;
        0.5). The exact shared-error model gives the first sighting of a crater the full exponent 1, which locked a
        lidar start-up onto a wrong early fix on a tuning drive (a catalog entry with no real crater under it); at
        0.5 the first sightings still count ~3x the uniform exponent.
    diameter_sigma_m, diameter_sigma_rel: detection diameter error, absolute (m) and relative, in quadrature.
    clutter_per_m2: density of unexplained detections relative to the matched-crater density (1/m^2): sets how far
        a detection may sit from every catalog crater before it counts as clutter (about 3 sigma by default).
    diameter_bin_ratio: ratio between successive diameter-bin edges.
    res_m: table cell size (m). half_size_m: minimum half width of the table window (m).
    max_cells: cap on bins x rows x cols; the cell size grows when a wider window is needed.
    """

    position_sigma_m: float = 3.0
    catalog_error_sightings: float = 10.0
    sighting_max_exponent: float = 0.5
    diameter_sigma_m: float = 1.0
    diameter_sigma_rel: float = 0.05
    clutter_per_m2: float = 1e-4
    diameter_bin_ratio: float = 1.3
    res_m: float = 0.5
    half_size_m: float = 80.0
    max_cells: int = 12_000_000

    def tempering(self, var_det: float, var_cat: float) -> float:
        """Exponent (0, 1] on the detection likelihood for detection / catalog position variances (m^2).

        A catalog error repeats at every sighting of a crater, so sightings are not independent: the exponent is
        the ratio of the true to the assumed information of ``catalog_error_sightings`` sightings (1 when the
        catalog is exact).
        """
        return (var_det + var_cat) / (var_det + self.catalog_error_sightings * var_cat)

    def sighting_exponents(self, var_det: float, var_cat: float, sightings: np.ndarray | None) -> np.ndarray | float:
        """Exponents on the detection likelihoods for detection / catalog position variances (m^2) when each
        detection's ``sightings`` count is known: k >= 1 for the k-th sighting of the catalog crater it was matched
        to (e.g. a prior-guided fit), 0 when unknown; None = all unknown (returns the uniform ``tempering``).

        With one catalog error shared by all sightings of a crater, k sightings carry the information of one
        measurement of variance ``var_cat + var_det / k``: the k-th adds (var_det + var_cat) x (1 / (var_cat +
        var_det / k) - 1 / (var_cat + var_det / (k - 1))), so the first sighting counts fully and later ones less
        and less. That increment is capped at ``sighting_max_exponent`` and floored at the uniform exponent (which
        unknown sightings keep), so repeat sightings still constrain the motion between them as before.
        """
        uniform = self.tempering(var_det, var_cat)
        if sightings is None:
            return uniform
        k = np.asarray(sightings, dtype=float)
        known = k >= 1
        out = np.full(k.shape, uniform)
        if known.any() and var_cat > 0.0:
            kk = k[known]
            previous = np.where(kk > 1, 1.0 / (var_cat + var_det / np.maximum(kk - 1.0, 1.0)), 0.0)
            exact = (var_det + var_cat) * (1.0 / (var_cat + var_det / kk) - previous)
            out[known] = np.maximum(np.minimum(exact, self.sighting_max_exponent), uniform)
        return out

    def diameter_sigma(self, diameter: np.ndarray) -> np.ndarray:
        """1-sigma diameter error (m) of a detection of a crater of ``diameter`` (m)."""
        return np.hypot(self.diameter_sigma_m, self.diameter_sigma_rel * np.asarray(diameter))


class LikelihoodField:
    """``log L`` tables (float32) on a square window of the map, one per diameter bin; see the module docstring."""

    def __init__(self, cmap: CraterMap, center_xy: tuple[float, float], half_size_m: float, sigma_m: float,
                 config: MeasurementConfig) -> None:
        self.sigma_m = float(sigma_m)
        dmin, dmax = (float(cmap.diameter.min()), float(cmap.diameter.max())) if len(cmap) else (1.0, 2.0)
        n_edges = int(np.ceil(np.log(dmax / dmin) / np.log(config.diameter_bin_ratio))) + 1
        # interior edges; bin 0 is (0, edge0), the last bin (edge_last, inf)
        self.edges = dmin * config.diameter_bin_ratio ** (np.arange(n_edges) + 0.5)
        nb = n_edges + 1
        res = config.res_m
        side = int(np.ceil(2.0 * half_size_m / res)) + 2
        if nb * side * side > config.max_cells:
            res = 2.0 * half_size_m / (np.sqrt(config.max_cells / nb) - 2.0)
            side = int(np.ceil(2.0 * half_size_m / res)) + 2
        self.res = float(res)
        self.x0 = center_xy[0] - 0.5 * side * res
        self.y0 = center_xy[1] - 0.5 * side * res
        self.side = side
        self.n_bins = nb
        self.log_clutter = float(np.log(config.clutter_per_m2))

        margin = _MARGIN_SIGMAS * sigma_m
        idx = cmap.query_bbox(self.x0 - margin, self.y0 - margin, self.x0 + side * res + margin,
                              self.y0 + side * res + margin)
        dens = np.zeros((nb, side, side), dtype=np.float32)
        if len(idx):
            w = self._bin_probabilities(cmap.diameter[idx], config)
            centres = (np.arange(side) + 0.5) * res
            gx = np.exp(-0.5 * ((centres[None, :] - (cmap.x[idx] - self.x0)[:, None]) / sigma_m) ** 2)
            gy = np.exp(-0.5 * ((centres[None, :] - (cmap.y[idx] - self.y0)[:, None]) / sigma_m) ** 2)
            gx, gy = gx.astype(np.float32), gy.astype(np.float32)
            use = w > _MIN_BIN_PROBABILITY
            w = (w / (2.0 * np.pi * sigma_m**2)).astype(np.float32)
            for b in np.nonzero(use.any(axis=0))[0]:  # separable: sum_j w_jb gy_j(row) gx_j(col)
                j = np.nonzero(use[:, b])[0]
                dens[b] = (gy[j].T * w[j, b]) @ gx[j]
        table = np.log(np.float32(config.clutter_per_m2) + dens)
        # the outermost ring is pure clutter, so a lookup clipped onto it reads "no crater"
        table[:, 0, :] = table[:, -1, :] = table[:, :, 0] = table[:, :, -1] = self.log_clutter
        # the bins tiled into one image (OpenCV's remap wants < 32767 pixels a side): bin b at tile (b // n, b % n)
        self._tiles_per_row = max(1, min(nb, (_REMAP_MAX_SIDE - 1) // side))
        n_rows = -(-nb // self._tiles_per_row)
        image = np.full((n_rows * side, self._tiles_per_row * side), self.log_clutter, dtype=np.float32)
        for b in range(nb):
            r, c = divmod(b, self._tiles_per_row)
            image[r * side:(r + 1) * side, c * side:(c + 1) * side] = table[b]
        self.image = image

    def _bin_probabilities(self, diameter: np.ndarray, config: MeasurementConfig) -> np.ndarray:
        """(m, n_bins) probability that a crater of each ``diameter`` is detected inside each diameter bin."""
        s = config.diameter_sigma(diameter)[:, None]
        cdf = ndtr((self.edges[None, :] - diameter[:, None]) / s)
        cdf = np.concatenate([np.zeros((len(diameter), 1)), cdf, np.ones((len(diameter), 1))], axis=1)
        return np.diff(cdf, axis=1)

    def contains(self, xmin: float, ymin: float, xmax: float, ymax: float) -> bool:
        """True when the box (map frame, m) lies inside the window, away from the clutter ring."""
        lo_x, lo_y = self.x0 + self.res, self.y0 + self.res
        hi_x, hi_y = self.x0 + (self.side - 1) * self.res, self.y0 + (self.side - 1) * self.res
        return xmin >= lo_x and ymin >= lo_y and xmax <= hi_x and ymax <= hi_y

    def bin_origins(self, diameter: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Image (column, row) pixel origins of the diameter bins of detections with ``diameter`` (m)."""
        row, col = np.divmod(np.searchsorted(self.edges, diameter), self._tiles_per_row)
        return col * self.side, row * self.side

    def log_likelihood(self, x: np.ndarray, y: np.ndarray, heading: np.ndarray, det: np.ndarray) -> np.ndarray:
        """``log L`` (float32, (n, k)) of detections ``det`` (k, >=3: x_fwd, y_left, diameter) seen from n poses.

        The poses (``x``, ``y`` in m, ``heading`` in rad, each (n,)) and every detection point must lie inside
        the window (check with ``contains``). The table coordinates of all (pose, detection) pairs come from one
        float32 matrix product, [1, x, y, cos, sin] per pose times the detection geometry, laid out as an OpenCV
        map, and one nearest-cell ``cv2.remap`` gathers them.
        """
        inv = 1.0 / self.res
        poses = np.empty((len(x), 5), dtype=np.float32)
        poses[:, 0] = 1.0
        poses[:, 1] = (x - self.x0) * inv - 0.5       # cell centres at integer coordinates
        poses[:, 2] = (y - self.y0) * inv - 0.5
        h = heading.astype(np.float32)
        poses[:, 3] = np.cos(h)
        poses[:, 4] = np.sin(h)
        zx, zy = det[:, 0] * inv, det[:, 1] * inv
        col0, row0 = self.bin_origins(det[:, 2])
        geom = np.zeros((5, len(det), 2), dtype=np.float32)   # column: x0 + c zx - s zy; row: y0 + s zx + c zy
        geom[0, :, 0], geom[1, :, 0], geom[3, :, 0], geom[4, :, 0] = col0, 1.0, zx, -zy
        geom[0, :, 1], geom[2, :, 1], geom[3, :, 1], geom[4, :, 1] = row0, 1.0, zy, zx
        coords = (poses @ geom.reshape(5, -1)).reshape(len(x), len(det), 2)
        return cv2.remap(self.image, coords, None, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=self.log_clutter)
