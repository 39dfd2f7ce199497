"""Rover sensors ray-cast against the terrain: an HDL-32E-like lidar and a PCAM-like stereo pair.

Rover frame: x forward, y left, z up, levelled, origin on the ground under the rover. Pose: any object with
``x``, ``y`` (map metres) and ``heading`` (radians CCW from map +x), e.g. ``onboard.geometry.Pose``.
Camera frames follow OpenCV (x right, y down, z forward).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import cv2
import numpy as np

from onboard.geometry import Pose
from sim.detail import terrain_detail
from sim.orbital import SensorNoise, exposure_for, nac_image
from sim.raycast import column_hits, march_distances
from sim.reflectance import HapkeParams
from sim.shading import ShadingField
from sim.terrain import Terrain


_MARCH_START_M = 0.2   # horizontal distance of the first ray-march sample from a sensor


class PoseLike(Protocol):
    """Anything with a map-frame position (m) and heading (rad, CCW from +x), e.g. onboard.Pose."""

    x: float
    y: float
    heading: float


@dataclass(frozen=True)
class LidarConfig:
    """Velodyne HDL-32E-like spinning lidar (angles in degrees, lengths in metres)."""

    n_beams: int = 32
    elevation_min_deg: float = -30.67
    elevation_max_deg: float = 10.67
    azimuth_step_deg: float = 0.16     # 2250 firings per revolution (10 Hz)
    range_noise_m: float = 0.02        # 1-sigma range error
    min_range_m: float = 1.0           # returns closer than this (rover body) are dropped
    max_range_m: float = 100.0
    mount_height_m: float = 1.8        # sensor origin above the ground under the rover (mast-mounted, as in the paper)
    march_step_m: float | None = None  # ray-march step; default half a DEM pixel

    def __post_init__(self) -> None:
        if self.n_beams < 1 or self.azimuth_step_deg <= 0:
            raise ValueError("LidarConfig: n_beams must be >= 1 and azimuth_step_deg > 0")
        if not -90 < self.elevation_min_deg <= self.elevation_max_deg < 90:
            raise ValueError("LidarConfig: need -90 < elevation_min_deg <= elevation_max_deg < 90")
        if not 0 < self.min_range_m < self.max_range_m or self.mount_height_m <= 0 or self.range_noise_m < 0:
            raise ValueError("LidarConfig: need 0 < min_range_m < max_range_m, mount_height_m > 0, range_noise_m >= 0")

    @property
    def elevations_rad(self) -> np.ndarray:
        """Beam elevation angles (rad), ascending."""
        return np.radians(np.linspace(self.elevation_min_deg, self.elevation_max_deg, self.n_beams))

    @classmethod
    def model(cls, name: str, **overrides: float) -> "LidarConfig":
        """The named :data:`LIDAR_MODELS` beam pattern with ``overrides`` (e.g. ``mount_height_m``); ValueError
        names the known models."""
        if name not in LIDAR_MODELS:
            raise ValueError(f"lidar model: expected one of {sorted(LIDAR_MODELS)}, got {name!r}")
        return cls(**{**LIDAR_MODELS[name], **overrides})


#: beam patterns of spinning lidars (evenly spaced beams over the vertical field of view; angles in degrees):
#: "hdl32" the default (Velodyne HDL-32E: 32 beams, +10.67 .. -30.67, 1.33 deg apart), "hdl64" a denser one
#: (Velodyne HDL-64E-like: 64 beams, +2.0 .. -24.9, 0.43 deg apart, 0.17 deg azimuth steps at 10 Hz), whose
#: rings lie ~0.9 m apart on flat ground 15 m from a 1.8 m mast, against ~3 m for the HDL-32E
LIDAR_MODELS: dict[str, dict[str, float]] = {
    "hdl32": {"n_beams": 32, "elevation_min_deg": -30.67, "elevation_max_deg": 10.67, "azimuth_step_deg": 0.16},
    "hdl64": {"n_beams": 64, "elevation_min_deg": -24.9, "elevation_max_deg": 2.0, "azimuth_step_deg": 0.17},
}


@dataclass(frozen=True)
class StereoConfig:
    """Chang'e PCAM-like rectified stereo pair on a mast (angles in degrees, lengths in metres)."""

    baseline_m: float = 0.27
    width_px: int = 1176
    height_px: int = 864
    hfov_deg: float = 19.7             # vertical FOV follows from square pixels (~14.5 deg)
    mast_height_m: float = 1.5         # camera centres above the ground under the rover
    mast_forward_m: float = 0.0        # camera centres ahead of the rover reference point
    tilt_deg: float = 10.0             # optical axes pitched down from the horizontal
    pan_deg: float = 0.0               # mast head turned CCW from the rover's +x (the pair turns about the mast)
    max_range_m: float = 100.0         # terrain beyond this shows as sky
    shadow_margin_m: float = 30.0      # terrain this far around the view casts shadows into it
    psf_sigma_px: float = 0.6
    noise: SensorNoise = SensorNoise(full_well_e=20000.0, read_noise_e=30.0)
    exposure_percentile: float = 99.5  # auto-exposure: this percentile of the left image just below saturation
    march_step_m: float | None = None  # ray-march step; default half a DEM pixel

    def __post_init__(self) -> None:
        if self.width_px < 8 or self.height_px < 8 or not 0 < self.hfov_deg < 170:
            raise ValueError("StereoConfig: need width_px, height_px >= 8 and 0 < hfov_deg < 170")
        if self.baseline_m <= 0 or self.mast_height_m <= 0 or self.max_range_m <= 1.0:
            raise ValueError("StereoConfig: baseline_m, mast_height_m must be > 0 and max_range_m > 1")
        if not -80 < self.tilt_deg < 80:
            raise ValueError("StereoConfig: tilt_deg must be in (-80, 80)")
        if not -180 <= self.pan_deg <= 180:
            raise ValueError("StereoConfig: pan_deg must be in [-180, 180]")

    @property
    def K(self) -> np.ndarray:
        """3x3 intrinsic matrix shared by both (rectified) cameras."""
        f = 0.5 * self.width_px / np.tan(np.radians(0.5 * self.hfov_deg))
        return np.array([[f, 0.0, 0.5 * (self.width_px - 1)], [0.0, f, 0.5 * (self.height_px - 1)],
                         [0.0, 0.0, 1.0]])


def _level_axes() -> np.ndarray:
    """Columns: OpenCV camera axes (right, down, forward) of a level forward camera, in the rover frame."""
    return np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])


def _pitch_down(tilt_rad: float) -> np.ndarray:
    """Rotation (camera frame) pitching the optical axis down by ``tilt_rad``."""
    c, s = np.cos(tilt_rad), np.sin(tilt_rad)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, s], [0.0, -s, c]])


def lidar_scan(terrain: Terrain, pose: PoseLike, config: LidarConfig = LidarConfig(), seed: int = 0) -> np.ndarray:
    """One lidar revolution at ``pose``: (N, 3) float32 points (x forward, y left, z up) in the rover frame."""
    rng = np.random.default_rng(seed)
    ground = float(terrain.height_at(pose.x, pose.y))
    z0 = ground + config.mount_height_m
    az_rover = np.radians(np.arange(0.0, 360.0, config.azimuth_step_deg))
    elev = config.elevations_rad
    d = march_distances(_MARCH_START_M, config.max_range_m, config.march_step_m or 0.5 * terrain.res_m)
    d_hit = column_hits(terrain, pose.x, pose.y, z0, az_rover + pose.heading, np.tan(elev), d)   # (A, B)
    rng_m = d_hit / np.cos(elev)[None, :]
    rng_m = rng_m + config.range_noise_m * rng.standard_normal(rng_m.shape)
    ok = np.isfinite(rng_m) & (rng_m >= config.min_range_m) & (rng_m <= config.max_range_m)
    a = np.broadcast_to(az_rover[:, None], rng_m.shape)[ok]
    e = np.broadcast_to(elev[None, :], rng_m.shape)[ok]
    r = rng_m[ok]
    return np.stack([r * np.cos(e) * np.cos(a), r * np.cos(e) * np.sin(a),
                     config.mount_height_m + r * np.sin(e)], axis=1).astype(np.float32)


def local_shading(terrain: Terrain, bbox_m: tuple[float, float, float, float], sun_azimuth_deg: float,
                  sun_incidence_deg: float, params: HapkeParams | None = None) -> ShadingField:
    """ShadingField on the terrain window ``bbox_m`` = (xmin, ymin, xmax, ymax) in map metres, with sub-DEM detail."""
    xmin, ymin, xmax, ymax = bbox_m
    c0, r0 = terrain.map_to_pixel(xmin, ymax)
    c1, r1 = terrain.map_to_pixel(xmax, ymin)
    h, w = terrain.height.shape
    r0, r1 = max(0, int(np.floor(r0))), min(h, int(np.ceil(r1)) + 1)
    c0, c1 = max(0, int(np.floor(c0))), min(w, int(np.ceil(c1)) + 1)
    if r1 - r0 < 2 or c1 - c0 < 2:
        raise ValueError(f"pose: view window {tuple(round(v, 1) for v in bbox_m)} m is outside the terrain "
                         f"{terrain.bounds_m}")
    return ShadingField(terrain.height[r0:r1, c0:c1], terrain.res_m, terrain.x_west_m + c0 * terrain.res_m,
                        terrain.y_north_m - r0 * terrain.res_m, terrain.albedo[r0:r1, c0:c1],
                        sun_azimuth_deg, sun_incidence_deg, params=params,
                        detail=terrain_detail(terrain))


def _view_bbox(pose: PoseLike, config: StereoConfig, margin_m: float) -> tuple[float, float, float, float]:
    """Map-frame box holding everything the stereo cameras can see, grown by ``margin_m`` (casters of shadows)."""
    half = np.radians(0.5 * config.hfov_deg) * 1.3 + 0.05       # corner rays of the pitched camera spread wider
    angles = pose.heading + np.linspace(-half, half, 9)
    xs = np.concatenate([[pose.x], pose.x + config.max_range_m * np.cos(angles)])
    ys = np.concatenate([[pose.y], pose.y + config.max_range_m * np.sin(angles)])
    return xs.min() - margin_m, ys.min() - margin_m, xs.max() + margin_m, ys.max() + margin_m


def stereo_pair(terrain: Terrain, pose: PoseLike, config: StereoConfig = StereoConfig(),
                sun_azimuth_deg: float = 135.0, sun_incidence_deg: float = 60.0, seed: int = 0,
                params: HapkeParams | None = None) -> tuple[np.ndarray, np.ndarray, dict]:
    """Rectified stereo images (left, right uint8 (H, W)) at ``pose`` and their calibration.

    calib: ``K`` (3x3), ``baseline_m``, ``width``, ``height``, and per camera ``R_rover_cam`` (columns = camera
    axes in the rover frame) and ``t_rover_cam`` (camera centre in the rover frame, m).
    """
    pan = np.radians(config.pan_deg)
    head = Pose(pose.x, pose.y, pose.heading + pan)     # the mast head's frame: the rover's turned by pan
    c, s = np.cos(pan), np.sin(pan)
    rover_from_head = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    shading = local_shading(terrain, _view_bbox(head, config, config.shadow_margin_m), sun_azimuth_deg,
                            sun_incidence_deg, params)
    r_head_cam = _level_axes() @ _pitch_down(np.radians(config.tilt_deg))
    calib = {"K": config.K.tolist(), "baseline_m": config.baseline_m, "width": config.width_px,
             "height": config.height_px, "rectified": True, "pan_deg": config.pan_deg}
    radiance = []
    for name, side in (("left", 0.5), ("right", -0.5)):
        t_rc = (np.array([config.mast_forward_m, 0.0, config.mast_height_m])
                + rover_from_head @ np.array([0.0, side * config.baseline_m, 0.0]))   # pans about the mast
        radiance.append(_render_camera(terrain, shading, head, rover_from_head.T @ t_rc, r_head_cam, config))
        calib[name] = {"R_rover_cam": (rover_from_head @ r_head_cam).tolist(), "t_rover_cam": t_rc.tolist()}
    # auto-exposure on the left image, shared by both cameras
    exposure = exposure_for(radiance[0], percentile=config.exposure_percentile)
    calib["exposure_if_full_scale"] = exposure
    images = [nac_image(r, seed + k, psf_sigma_px=config.psf_sigma_px, noise=config.noise, exposure=exposure)
              for k, r in enumerate(radiance)]
    return images[0], images[1], calib


def _render_camera(terrain: Terrain, shading: ShadingField, pose: PoseLike, t_rover_cam: np.ndarray,
                   r_rover_cam: np.ndarray, config: StereoConfig) -> np.ndarray:
    """I/F image of one pitched camera: render a level virtual camera column by column, then warp (homography)."""
    K = config.K
    f = K[0, 0]
    pitch = _level_axes().T @ r_rover_cam                 # real camera frame -> level camera frame
    w, h = config.width_px, config.height_px
    border = np.concatenate([np.stack([np.linspace(0, w - 1, 64), np.full(64, y)], 1) for y in (0, h - 1)] +
                            [np.stack([np.full(64, x), np.linspace(0, h - 1, 64)], 1) for x in (0, w - 1)])
    rays = pitch @ np.linalg.inv(K) @ np.vstack([border.T, np.ones(len(border))])
    uv = rays[:2] / rays[2]
    (x_lo, y_lo), (x_hi, y_hi) = uv.min(axis=1), uv.max(axis=1)
    vw, vh = int(np.ceil((x_hi - x_lo) * f)) + 3, int(np.ceil((y_hi - y_lo) * f)) + 3
    cx, cy = -x_lo * f + 1.0, -y_lo * f + 1.0
    xc = (np.arange(vw) - cx) / f                           # level camera: x right / z forward per column
    yc = (np.arange(vh) - cy) / f
    heading = pose.heading
    cam_xy = np.array([pose.x, pose.y]) + np.array([[np.cos(heading), -np.sin(heading)],
                                                    [np.sin(heading), np.cos(heading)]]) @ t_rover_cam[:2]
    z0 = float(terrain.height_at(pose.x, pose.y)) + t_rover_cam[2]
    azimuth = heading + np.arctan2(-xc, 1.0)                # map-frame direction of each column
    horiz = np.sqrt(1.0 + xc * xc)
    tan_e = -yc[None, :] / horiz[:, None]                   # (columns, rows)
    d = march_distances(_MARCH_START_M, config.max_range_m, config.march_step_m or 0.5 * terrain.res_m)
    d_hit = column_hits(terrain, cam_xy[0], cam_xy[1], z0, azimuth, tan_e, d).T.astype(np.float32)  # (rows, cols)
    sky = ~np.isfinite(d_hit)
    d_hit[sky] = 1.0
    cos_a, sin_a = np.cos(azimuth).astype(np.float32)[None, :], np.sin(azimuth).astype(np.float32)[None, :]
    x_hit = np.float32(cam_xy[0]) + d_hit * cos_a
    y_hit = np.float32(cam_xy[1]) + d_hit * sin_a
    dz = d_hit * tan_e.T.astype(np.float32)
    rng_m = np.sqrt(d_hit * d_hit + dz * dz)
    to_cam = np.stack([-d_hit * cos_a, -d_hit * sin_a, -dz], axis=-1) / rng_m[..., None]
    virtual = shading.radiance(x_hit, y_hit, to_cam, rng_m / f)
    virtual[sky] = 0.0
    k_virtual = np.array([[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]])
    homography = k_virtual @ pitch @ np.linalg.inv(K)        # real pixel -> virtual pixel
    return cv2.warpPerspective(virtual.astype(np.float32), homography, (w, h),
                               flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
