"""Chang'e LCAM stand-in: a nadir pinhole camera descending over the site, rendered by ray casting.

Cameras follow OpenCV (x right, y down, z forward); ``q_world_to_cam`` = [w, x, y, z] rotates map-frame
vectors (x east, y north, z up) into the camera frame; ``center_m`` is the camera centre in the map frame.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from sim.detail import terrain_detail
from sim.orbital import SensorNoise, nac_image
from sim.raycast import sample_heights
from sim.reflectance import HapkeParams
from sim.render import cast_shadows, check_sun
from sim.shading import ShadingField, flat_exposure
from sim.terrain import Terrain

# camera axes (right, down, forward) of a nadir camera with image top = north, as columns in the map frame
_NADIR = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])


@dataclass(frozen=True)
class DescentConfig:
    """Descent trajectory and camera (LCAM-like); lengths in metres, angles in degrees."""

    n_frames: int = 40
    altitude_start_m: float = 1000.0   # lowered automatically when the footprint would leave the site
    altitude_end_m: float = 100.0
    fov_deg: float = 45.0
    width_px: int = 1024
    height_px: int = 1024
    footprint_fill: float = 0.85       # largest footprint / site size allowed for the first frame
    jitter_deg: float = 0.7            # attitude jitter, 1-sigma per axis
    drift_m: float = 0.02              # lateral drift per metre of descent, 1-sigma per axis
    psf_sigma_px: float = 0.6
    noise: SensorNoise = field(default_factory=lambda: SensorNoise(full_well_e=15000.0, read_noise_e=30.0))
    exposure_gain: float = 2.2         # full scale = this x the I/F of level ground from the zenith
    ray_iterations: int = 8            # at most this many fixed-point iterations of the ray / terrain intersection
    ray_tolerance_m: float = 0.005     # ... stopping when no ray moves more than this

    def __post_init__(self) -> None:
        if self.n_frames < 1:
            raise ValueError(f"n_frames must be >= 1, got {self.n_frames}")
        if not 0 < self.altitude_end_m <= self.altitude_start_m:
            raise ValueError("DescentConfig: need 0 < altitude_end_m <= altitude_start_m")
        if not 1 < self.fov_deg < 120 or self.width_px < 8 or self.height_px < 8:
            raise ValueError("DescentConfig: need 1 < fov_deg < 120 and width_px, height_px >= 8")
        if self.jitter_deg < 0 or self.drift_m < 0 or not 0 < self.footprint_fill <= 1:
            raise ValueError("DescentConfig: need jitter_deg, drift_m >= 0 and 0 < footprint_fill <= 1")

    @property
    def focal_px(self) -> float:
        """Focal length in pixels (horizontal FOV = fov_deg)."""
        return 0.5 * self.width_px / np.tan(np.radians(0.5 * self.fov_deg))

    def intrinsics(self) -> dict:
        """fx, fy, cx, cy (pixels, pixel centres at integers), width, height."""
        f = self.focal_px
        return {"fx": f, "fy": f, "cx": 0.5 * (self.width_px - 1), "cy": 0.5 * (self.height_px - 1),
                "width": self.width_px, "height": self.height_px}

    def start_altitude(self, site_size_m: float) -> float:
        """Highest altitude (m above the site mean) whose footprint fits ``footprint_fill`` of the site."""
        fit = self.footprint_fill * site_size_m / (2.0 * np.tan(np.radians(0.5 * self.fov_deg)))
        if fit < self.altitude_end_m:
            raise ValueError(f"site of {site_size_m} m is too small for a descent ending at {self.altitude_end_m} m")
        return min(self.altitude_start_m, fit)


@dataclass(frozen=True)
class DescentFrame:
    """One camera of the descent: map-frame centre (m), world-to-camera rotation, altitude above the mean (m)."""

    name: str
    center_m: np.ndarray
    R_world_to_cam: np.ndarray
    altitude_m: float

    def to_json(self) -> dict:
        """cameras.json entry (q_world_to_cam = [w, x, y, z])."""
        x, y, z, w = Rotation.from_matrix(self.R_world_to_cam).as_quat()
        return {"name": self.name, "center_m": [float(v) for v in self.center_m],
                "q_world_to_cam": [float(w), float(x), float(y), float(z)], "altitude_m": float(self.altitude_m)}


def descent_trajectory(terrain: Terrain, config: DescentConfig, seed: int) -> list[DescentFrame]:
    """Camera poses from the start altitude down to ``altitude_end_m`` (geometric spacing), drifting and jittering.

    The descent ends near the site centre; the lateral offset is a random walk scaled by ``drift_m`` per metre
    of descent, kept so that every footprint stays inside the site.
    """
    rng = np.random.default_rng(seed)
    size = terrain.config.size_m
    top = config.start_altitude(size)
    altitudes = np.geomspace(top, config.altitude_end_m, config.n_frames)
    drop = np.abs(np.diff(altitudes, prepend=altitudes[0]))
    steps = rng.standard_normal((config.n_frames, 2)) * (config.drift_m * drop)[:, None]
    offset = np.cumsum(steps[::-1], axis=0)[::-1]          # zero drift left at the last frame
    offset -= offset[-1]
    half_fp = altitudes * np.tan(np.radians(0.5 * config.fov_deg)) * 1.15
    room = np.clip(0.5 * size - half_fp, 0.0, None)[:, None]
    offset = np.clip(offset, -room, room)
    ground = float(np.mean(terrain.height))
    frames = []
    for k, (alt, (dx, dy)) in enumerate(zip(altitudes, offset)):
        jitter = Rotation.from_rotvec(np.radians(config.jitter_deg) * rng.standard_normal(3)).as_matrix()
        r_world_cam = _NADIR @ jitter                       # columns: camera axes in the map frame
        frames.append(DescentFrame(f"frame_{k:04d}.png", np.array([dx, dy, ground + alt]), r_world_cam.T, alt))
    return frames


class DescentRenderer:
    """Renders descent frames of one terrain and sun; shading inputs are cached per pyramid level."""

    def __init__(self, terrain: Terrain, sun_azimuth_deg: float, sun_incidence_deg: float,
                 config: DescentConfig = DescentConfig(), params: HapkeParams | None = None):
        check_sun(sun_azimuth_deg, sun_incidence_deg)
        self.terrain, self.config, self.params = terrain, config, params
        self.sun = (sun_azimuth_deg, sun_incidence_deg)
        self.exposure = flat_exposure(sun_incidence_deg, config.exposure_gain, params)
        self.detail = terrain_detail(terrain)
        self._lit0 = cast_shadows(terrain.height, terrain.res_m, sun_azimuth_deg, sun_incidence_deg)
        self._levels: dict[int, tuple[Terrain, ShadingField]] = {}

    def _level(self, gsd_m: float) -> tuple[Terrain, ShadingField]:
        """(height grid, shading field) at the coarsest power-of-two pyramid level not coarser than ``gsd_m``."""
        t = self.terrain
        level = int(max(0, np.floor(np.log2(max(gsd_m / t.res_m, 1.0)))))
        if level not in self._levels:
            grid, lit = (t, self._lit0) if level == 0 else (_downsampled(t, 2 ** level),
                                                             _area_resize(self._lit0, 2 ** level))
            shading = ShadingField(grid.height, grid.res_m, grid.x_west_m, grid.y_north_m, grid.albedo,
                                   *self.sun, params=self.params, detail=self.detail, lit=lit)
            self._levels[level] = (grid, shading)
        return self._levels[level]

    def render(self, frame: DescentFrame, seed: int) -> np.ndarray:
        """uint8 (height_px, width_px) image of one frame."""
        c = self.config
        f = c.focal_px
        grid, shading = self._level(frame.altitude_m / f)
        u, v = np.meshgrid(np.arange(c.width_px, dtype=np.float32), np.arange(c.height_px, dtype=np.float32))
        intr = c.intrinsics()
        rays_cam = np.stack([(u - intr["cx"]) / f, (v - intr["cy"]) / f, np.ones_like(u)], axis=-1)
        rays = rays_cam @ frame.R_world_to_cam.astype(np.float32)      # map-frame directions (row vectors)
        if np.any(rays[..., 2] >= -1e-3):
            raise ValueError(f"{frame.name}: camera looks at or above the horizon")
        cx, cy, cz = (float(a) for a in frame.center_m)
        t = (np.float32(np.mean(grid.height)) - np.float32(cz)) / rays[..., 2]
        for _ in range(c.ray_iterations):              # fixed point t = (h(x(t)) - z_c) / d_z, contracting
            x, y = np.float32(cx) + t * rays[..., 0], np.float32(cy) + t * rays[..., 1]
            t_new = (sample_heights(grid, x, y) - np.float32(cz)) / rays[..., 2]
            converged = float(np.max(np.abs(t_new - t))) < c.ray_tolerance_m
            t = t_new
            if converged:
                break
        x, y = np.float32(cx) + t * rays[..., 0], np.float32(cy) + t * rays[..., 1]
        norm = np.sqrt((rays * rays).sum(axis=-1))
        to_cam = -rays / norm[..., None]
        pixel_m = t * norm / np.float32(f)
        radiance = shading.radiance(x, y, to_cam, pixel_m)
        return nac_image(radiance, seed, psf_sigma_px=c.psf_sigma_px, noise=c.noise, exposure=self.exposure)


def _area_resize(raster: np.ndarray, factor: int) -> np.ndarray:
    """Area-average ``raster`` over ``factor`` x ``factor`` pixel blocks."""
    size = (max(2, raster.shape[1] // factor), max(2, raster.shape[0] // factor))
    return cv2.resize(raster, size, interpolation=cv2.INTER_AREA)


def _downsampled(terrain: Terrain, factor: int) -> Terrain:
    """The terrain's height and albedo averaged onto pixels ``factor`` times larger (same extent and truth)."""
    height = _area_resize(terrain.height, factor)
    res = terrain.res_m * terrain.height.shape[1] / height.shape[1]
    return dataclasses.replace(terrain, height=height, albedo=_area_resize(terrain.albedo, factor), res_m=res)
