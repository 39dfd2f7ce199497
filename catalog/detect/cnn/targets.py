"""Training targets of :class:`~catalog.detect.cnn.model.CraterNet` for one patch.

A crater of diameter ``D`` (patch pixels) inside the trained range ``[d_min_px, d_max_px]`` puts a
Gaussian peak (value 1 at its nearest grid cell) on the heatmap; the cells close to that peak carry
its ``log D`` and the offset from the cell to the exact centre. Craters just outside the range (see
:class:`TargetConfig`) are "don't care" discs, so the network is not punished at the level boundaries.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from catalog.detect.cnn.model import ModelConfig
from catalog.detect.cnn.preprocess import input_to_level_px


@dataclass(frozen=True)
class TargetConfig:
    """Target rendering parameters.

    sigma_frac: heatmap Gaussian sigma as a fraction of D, in grid cells (0.08).
    sigma_min_cells: lower bound of that sigma (0.6 cells).
    ignore_below_px: craters in ``[ignore_below_px, d_min_px)`` are ignored, not negatives (4 px).
    ignore_above_px: craters in ``(d_max_px, ignore_above_px]`` are ignored (80 px).
    regression_min_heat: regression is supervised where the owning peak's Gaussian >= this (0.5).
    """

    sigma_frac: float = 0.08
    sigma_min_cells: float = 0.6
    ignore_below_px: float = 4.0
    ignore_above_px: float = 80.0
    regression_min_heat: float = 0.5


@dataclass
class PatchTargets:
    """Per-cell targets on a (G, G) grid: ``heat`` in [0, 1], ``heat_weight`` (0 = ignore),
    ``regression`` (3, G, G) = log D, d_col, d_row, and ``regression_weight`` (G, G)."""

    heat: np.ndarray
    heat_weight: np.ndarray
    regression: np.ndarray
    regression_weight: np.ndarray


def _ignore_discs(weight: np.ndarray, uv: np.ndarray, diameter: np.ndarray, stride: int) -> None:
    """Zero ``weight`` (G, G) within D / 4 (at least one cell) of each grid point ``uv`` (k, 2: column, row)."""
    if len(uv) == 0:
        return
    cells = np.arange(weight.shape[0], dtype=np.float32)
    radius = np.maximum(1.0, diameter / (4.0 * stride))
    d_col = (cells[None, :] - uv[:, :1]) ** 2  # (k, G)
    d_row = (cells[None, :] - uv[:, 1:]) ** 2
    inside = (d_col[:, None, :] + d_row[:, :, None] <= (radius ** 2)[:, None, None]).any(axis=0)
    weight[inside] = 0.0


def render_targets(craters: np.ndarray, patch_px: int, model: ModelConfig, config: TargetConfig = TargetConfig(),
                   ignored: np.ndarray | None = None) -> PatchTargets:
    """Targets for a square patch of ``patch_px`` pixels holding ``craters`` (k, 3) in patch pixels;
    ``ignored`` (j, 3) circles become don't-care discs whatever their size."""
    grid = patch_px // model.stride
    heat = np.zeros((grid, grid), np.float32)
    owner_heat = np.zeros((grid, grid), np.float32)
    heat_weight = np.ones((grid, grid), np.float32)
    regression = np.zeros((3, grid, grid), np.float32)
    cells = np.arange(grid, dtype=np.float32)
    craters = np.asarray(craters, np.float32).reshape(-1, 3)
    ignored = np.zeros((0, 3), np.float32) if ignored is None else np.asarray(ignored, np.float32).reshape(-1, 3)
    in_range = (craters[:, 2] >= model.d_min_px) & (craters[:, 2] <= model.d_max_px)
    near_range = ~in_range & (craters[:, 2] >= config.ignore_below_px) & (craters[:, 2] <= config.ignore_above_px)
    dont_care = np.concatenate([ignored[ignored[:, 2] <= config.ignore_above_px], craters[near_range]])
    _ignore_discs(heat_weight, input_to_level_px(dont_care[:, :2], model.stride), dont_care[:, 2], model.stride)
    craters = craters[in_range]
    for (u, v), diameter in zip(input_to_level_px(craters[:, :2], model.stride), craters[:, 2]):
        cu, cv = int(round(float(u))), int(round(float(v)))
        if not (0 <= cu < grid and 0 <= cv < grid):
            continue
        sigma = max(config.sigma_min_cells, config.sigma_frac * diameter / model.stride)
        reach = int(np.ceil(3.0 * sigma))
        c0, c1 = max(0, cu - reach), min(grid, cu + reach + 1)
        r0, r1 = max(0, cv - reach), min(grid, cv + reach + 1)
        gu, gv = cells[c0:c1] - cu, cells[r0:r1] - cv
        gauss = np.exp(-(gu[None, :] ** 2 + gv[:, None] ** 2) / (2.0 * sigma ** 2)).astype(np.float32)
        np.maximum(heat[r0:r1, c0:c1], gauss, out=heat[r0:r1, c0:c1])
        win = owner_heat[r0:r1, c0:c1]
        take = gauss > win
        win[take] = gauss[take]
        regression[0, r0:r1, c0:c1][take] = np.log(diameter)
        regression[1, r0:r1, c0:c1][take] = (u - cells[c0:c1][None, :] + np.zeros_like(gauss))[take]
        regression[2, r0:r1, c0:c1][take] = (v - cells[r0:r1][:, None] + np.zeros_like(gauss))[take]
    heat_weight[heat > 0] = 1.0
    regression_weight = (owner_heat >= config.regression_min_heat).astype(np.float32)
    return PatchTargets(heat=heat, heat_weight=heat_weight, regression=regression,
                        regression_weight=regression_weight)
