"""Shading of arbitrary ground points seen from arbitrary directions (perspective cameras).

A ShadingField holds, on a DEM grid, the surface slopes, the cast-shadow lit fraction and the albedo for one
sun; ``radiance`` samples them at map points, adds sub-DEM detail slopes and evaluates the reflectance with the
true per-point illumination and viewing geometry.
"""
from __future__ import annotations

import cv2
import numpy as np

from sim.detail import SurfaceDetail
from sim.reflectance import HapkeParams, reflectance
from sim.render import FILL_LIGHT, cast_shadows, check_sun, level_ground, sun_vector


def flat_exposure(sun_incidence_deg: float, gain: float, params: HapkeParams | None = None) -> float:
    """Full-scale I/F of a camera: ``gain`` x the Hapke I/F of level ground under this sun seen from the zenith."""
    return gain * max(level_ground("hapke", sun_incidence_deg, params), 1e-4)


class ShadingField:
    """Illumination inputs on a grid (row 0 = north) with origin (x_west_m, y_north_m) and pixel ``res_m``."""

    def __init__(self, height: np.ndarray, res_m: float, x_west_m: float, y_north_m: float,
                 albedo: np.ndarray | None, sun_azimuth_deg: float, sun_incidence_deg: float,
                 model: str = "hapke", params: HapkeParams | None = None, detail: SurfaceDetail | None = None,
                 lit: np.ndarray | None = None, fill: float = FILL_LIGHT):
        check_sun(sun_azimuth_deg, sun_incidence_deg)
        self.res_m, self.x_west_m, self.y_north_m = res_m, x_west_m, y_north_m
        self.sun = sun_vector(sun_azimuth_deg, sun_incidence_deg).astype(np.float32)
        self.model, self.params, self.detail = model, params, detail
        self.fill_if = np.float32(fill * level_ground(model, sun_incidence_deg, params))   # see render_ortho
        gy, gx = np.gradient(height.astype(np.float32), np.float32(res_m))
        # ``lit`` may be passed in, e.g. shadows cast at full resolution and averaged onto a coarser grid
        lit = lit if lit is not None else cast_shadows(height, res_m, sun_azimuth_deg, sun_incidence_deg)
        albedo = np.ones_like(gx) if albedo is None else albedo.astype(np.float32)
        # channels: dz/dx_east, dz/dy_north (rows run south), albedo, lit fraction; one remap samples all four
        self.grid = cv2.merge([gx, -gy, albedo, lit.astype(np.float32)])

    def radiance(self, x_m: np.ndarray, y_m: np.ndarray, to_viewer: np.ndarray, pixel_m: np.ndarray | float
                 ) -> np.ndarray:
        """I/F (float32, shape of ``x_m``) at map points seen along unit vectors ``to_viewer`` (..., 3).

        ``pixel_m`` is the ground footprint of a pixel there (m), which selects how much sub-DEM detail shows.
        """
        col = ((np.asarray(x_m) - self.x_west_m) / self.res_m - 0.5).astype(np.float32)
        row = ((self.y_north_m - np.asarray(y_m)) / self.res_m - 0.5).astype(np.float32)
        sampled = cv2.remap(self.grid, col, row, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        sx, sy, albedo, lit = (sampled[..., k] for k in range(4))
        if self.detail is not None:
            dx, dy = self.detail.slopes(x_m, y_m, pixel_m)
            sx, sy = sx + dx, sy + dy
        norm = np.sqrt(sx * sx + sy * sy + 1.0)
        nx, ny, nz = -sx / norm, -sy / norm, 1.0 / norm
        v = np.asarray(to_viewer, np.float32)
        s = self.sun
        mu0 = nx * s[0] + ny * s[1] + nz * s[2]
        # the ray caster only returns visible DEM surfaces: sub-DEM facets turned away from the viewer are seen
        # at grazing emission rather than dropped (they would be hidden behind a neighbour facet)
        mu = np.maximum(nx * v[..., 0] + ny * v[..., 1] + nz * v[..., 2], np.float32(0.05))
        cos_g = v[..., 0] * s[0] + v[..., 1] * s[1] + v[..., 2] * s[2]
        out = reflectance(self.model, mu0, mu, cos_g, self.params).astype(np.float32)
        return (out * lit + self.fill_if) * albedo
