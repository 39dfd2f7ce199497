"""Stereo front end: rectified pair -> SGBM disparity -> rover-frame point cloud -> geometric crater detector.

The three failure cases reported for Chang'e-4 PCAM stereo are handled by the detector design rather than by
special cases: the crater model is fitted to whatever part of the crater is in view (partly outside the field
of view, or the near rim below the image), and the ground model is anchored on the levelled rover frame
(z = 0 under the rover, slopes regularised towards level), so a crater filling the image is not taken as
ground.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np

from onboard.detect.cloud import CloudDetectorConfig, prepare_cloud
from onboard.detect.prior_guided import CatalogPrior, FieldOfView, detect_in_cloud
from onboard.detect.ground import GroundConfig
from onboard.detect.types import CraterDetections


@dataclass(frozen=True)
class StereoCalibration:
    """Rectified stereo geometry: left-camera intrinsics ``K`` (3x3, pixels), ``baseline_m`` (m), and the left
    camera in the rover frame: ``R_rover_from_cam`` (3x3, OpenCV camera axes x right, y down, z forward ->
    rover axes x forward, y left, z up) and ``center_rover_m`` (3,)."""

    K: np.ndarray
    baseline_m: float
    R_rover_from_cam: np.ndarray
    center_rover_m: np.ndarray

    @classmethod
    def from_dict(cls, calib: Mapping[str, Any]) -> StereoCalibration:
        """Parse the simulator's / rover's calibration dict: ``K``, ``baseline_m`` and ``left`` =
        {``R_rover_cam`` (columns = camera axes in the rover frame), ``t_rover_cam`` (m)}.

        Raises ValueError naming the missing or malformed key.
        """
        try:
            k = np.asarray(calib["K"], float).reshape(3, 3)
            b = float(calib["baseline_m"])
            r = np.asarray(calib["left"]["R_rover_cam"], float).reshape(3, 3)
            c = np.asarray(calib["left"]["t_rover_cam"], float).reshape(3)
        except KeyError as exc:
            raise ValueError(f"calib: missing key {exc.args[0]!r}") from None
        except (TypeError, ValueError) as exc:
            raise ValueError(f"calib: malformed value ({exc})") from None
        if not (b > 0 and k[0, 0] > 0 and np.all(np.isfinite(k)) and np.all(np.isfinite(r))):
            raise ValueError("calib: need a positive baseline and focal length and finite matrices")
        return cls(K=k, baseline_m=b, R_rover_from_cam=r, center_rover_m=c)

    def field_of_view(self, image_width_px: int, max_range_m: float) -> FieldOfView:
        """Horizontal field of view of the left camera on the ground (rover frame)."""
        axis = self.R_rover_from_cam[:, 2]
        half = float(np.arctan2(0.5 * image_width_px, self.K[0, 0]))
        return FieldOfView(sensor_xy=(float(self.center_rover_m[0]), float(self.center_rover_m[1])),
                           max_range_m=max_range_m, half_angle_rad=half, axis_rad=float(np.arctan2(axis[1], axis[0])))


@dataclass(frozen=True)
class StereoDetectorConfig:
    """Stereo detector parameters.

    downsample: images are shrunk by this integer factor before matching (speed; 2 keeps ~1 mrad/px).
    min_range_m: closest depth searched (sets the SGBM disparity range).
    block_size: SGBM block size (pixels, odd). uniqueness: SGBM uniqueness ratio (%).
    disparity_sigma_px: 1-sigma disparity error (pixels at the matching resolution).
    noise_floor_m: height noise added to the triangulation error (terrain texture, model error), m.
    point_stride: keep every ``point_stride``-th pixel in both directions when making the cloud.
    cloud: point-cloud detector settings; the ground window is wider than for lidar because stereo sees
        little of the plain around a large crater, and the blind depth / D floors (against a lidar ring effect)
        are off.
    """

    downsample: int = 2
    min_range_m: float = 3.0
    block_size: int = 5
    uniqueness: int = 10
    disparity_sigma_px: float = 0.3
    noise_floor_m: float = 0.03
    point_stride: int = 2
    cloud: CloudDetectorConfig = field(default_factory=lambda: CloudDetectorConfig(
        max_range_m=30.0, blind_min_depth_ratio=0.0, far_min_depth_ratio=0.0,
        ground=GroundConfig(window_sigma_m=4.0)))


def check_image(img: np.ndarray, name: str) -> np.ndarray:
    """Grayscale uint8 view of an image (H, W) or (H, W, 3); floats in [0, 1] are scaled. ValueError otherwise."""
    a = np.asarray(img)
    if a.ndim == 3 and a.shape[2] in (3, 4):
        a = cv2.cvtColor(a[..., :3].astype(np.float32), cv2.COLOR_RGB2GRAY)
    if a.ndim != 2 or min(a.shape) < 16:
        raise ValueError(f"{name}: expected a grayscale image of at least 16x16 pixels, got shape {np.shape(img)}")
    if a.dtype == np.uint8:
        return a
    a = a.astype(np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains NaN or inf")
    scale = 255.0 if a.max() <= 1.0 else 255.0 / max(a.max(), 1e-9)
    return np.clip(a * scale, 0, 255).astype(np.uint8)


def disparity(left: np.ndarray, right: np.ndarray, calib: StereoCalibration,
              config: StereoDetectorConfig = StereoDetectorConfig()) -> tuple[np.ndarray, np.ndarray]:
    """SGBM disparity of a rectified pair at the matching resolution; returns (disparity px, K scaled).

    Invalid pixels are NaN. ``left``/``right`` must have the same shape.
    """
    lg, rg = check_image(left, "left"), check_image(right, "right")
    if lg.shape != rg.shape:
        raise ValueError(f"right: shape {rg.shape} differs from left {lg.shape}")
    s = config.downsample
    if s > 1:
        size = (lg.shape[1] // s, lg.shape[0] // s)
        lg = cv2.resize(lg, size, interpolation=cv2.INTER_AREA)
        rg = cv2.resize(rg, size, interpolation=cv2.INTER_AREA)
    k = calib.K.copy()
    k[:2] /= s
    d_max = k[0, 0] * calib.baseline_m / config.min_range_m
    n_disp = int(16 * np.ceil(min(d_max, lg.shape[1] - 16) / 16))
    bs = config.block_size
    sgbm = cv2.StereoSGBM_create(minDisparity=0, numDisparities=max(n_disp, 16), blockSize=bs,
                                 P1=8 * bs * bs, P2=32 * bs * bs, disp12MaxDiff=1,
                                 uniquenessRatio=config.uniqueness, speckleWindowSize=100, speckleRange=2,
                                 mode=cv2.STEREO_SGBM_MODE_SGBM)
    # pad both images on the left by the disparity range so that SGBM also matches the left image's first
    # n_disp columns (otherwise invalid: ~27 % of the PCAM-like field of view at a 3 m minimum range)
    pad = max(n_disp, 16)
    lp, rp = (cv2.copyMakeBorder(a, 0, 0, pad, 0, cv2.BORDER_CONSTANT, value=0) for a in (lg, rg))
    disp = sgbm.compute(lp, rp)[:, pad:].astype(np.float32) / 16.0
    disp[disp <= 0.5] = np.nan
    return disp, k


def disparity_to_points(disp: np.ndarray, k: np.ndarray, calib: StereoCalibration,
                        config: StereoDetectorConfig = StereoDetectorConfig()) -> tuple[np.ndarray, np.ndarray]:
    """Rover-frame points (N, 3, m) and their height noise (N,, m) from a disparity map with intrinsics ``k``."""
    st = config.point_stride
    v, u = np.mgrid[0:disp.shape[0]:st, 0:disp.shape[1]:st]
    d = disp[v, u]
    ok = np.isfinite(d)
    u, v, d = u[ok].astype(float), v[ok].astype(float), d[ok].astype(float)
    f = k[0, 0]
    z = f * calib.baseline_m / d
    cam = np.column_stack([(u - k[0, 2]) * z / f, (v - k[1, 2]) * z / k[1, 1], z])
    rays = cam @ calib.R_rover_from_cam.T
    pts = rays + calib.center_rover_m
    sigma_range = z ** 2 * config.disparity_sigma_px / (f * calib.baseline_m) * np.linalg.norm(cam, axis=1) / z
    vertical = np.abs(rays[:, 2]) / np.linalg.norm(rays, axis=1)
    sigma = config.noise_floor_m + sigma_range * (vertical + 0.1)
    return pts, sigma


def detect_stereo(left: np.ndarray, right: np.ndarray, calib: Mapping[str, Any] | StereoCalibration,
                  config: StereoDetectorConfig = StereoDetectorConfig(),
                  prior: CatalogPrior | None = None) -> CraterDetections:
    """Craters (rover frame, metres) in a rectified stereo pair with its calibration (dict or StereoCalibration).

    With a ``prior`` the catalog craters predicted in the field of view are fitted first (prior-guided mode).
    Raises ValueError on malformed images or calibration; a pair with no valid disparity gives no detections.
    """
    cal = calib if isinstance(calib, StereoCalibration) else StereoCalibration.from_dict(calib)
    pts, sigma = stereo_cloud(left, right, cal, config)
    fov = cal.field_of_view(np.shape(left)[1], config.cloud.max_range_m)
    cloud = prepare_cloud(pts, sigma, config.cloud, sensor=tuple(cal.center_rover_m))
    return detect_in_cloud(cloud, config.cloud, fov, prior)


def stereo_cloud(left: np.ndarray, right: np.ndarray, calib: StereoCalibration,
                 config: StereoDetectorConfig = StereoDetectorConfig()) -> tuple[np.ndarray, np.ndarray]:
    """Rover-frame point cloud (N, 3, m) and per-point height noise (N,, m) of a rectified stereo pair."""
    disp, k = disparity(left, right, calib, config)
    return disparity_to_points(disp, k, calib, config)
