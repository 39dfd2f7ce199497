"""Bundle adjustment of the descent with ground control (pycolmap / Ceres, robust loss).

The adjusted problem is rebuilt as a fresh pycolmap reconstruction: every frame (fixed intrinsics) with its
tie-point observations plus its control observations; control points are orbital map points held constant,
so they fix the datum (position, attitude and scale) while the tie points carry it between frames.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import pycolmap

from catalog.ortho.cameras import FramePose, Intrinsics
from catalog.ortho.features import COLMAP_PIXEL_OFFSET

log = logging.getLogger(__name__)


@dataclass
class Observations:
    """Image measurements (OpenCV px): ``cam`` frame index, ``uv`` pixel and ``target`` point index of each;
    control observations also carry their fixed map point in ``xyz`` (m)."""

    cam: np.ndarray
    uv: np.ndarray
    target: np.ndarray | None = None
    xyz: np.ndarray | None = None


@dataclass
class AdjustResult:
    """Adjusted poses and tie points (map frame, m) and the final residual norms (px) of both kinds."""

    poses: list[FramePose]
    points: np.ndarray
    tie_residual_px: np.ndarray
    control_residual_px: np.ndarray


def _camera(intr: Intrinsics) -> pycolmap.Camera:
    return pycolmap.Camera(model="PINHOLE", width=intr.width, height=intr.height, camera_id=1,
                           params=[intr.fx, intr.fy, intr.cx + COLMAP_PIXEL_OFFSET, intr.cy + COLMAP_PIXEL_OFFSET])


def _residuals(poses: list[FramePose], cam: np.ndarray, xyz: np.ndarray, uv: np.ndarray,
               intr: Intrinsics) -> np.ndarray:
    R = np.stack([p.R for p in poses])[cam]
    C = np.stack([p.C for p in poses])[cam]
    pc = np.einsum("nij,nj->ni", R, xyz - C)
    proj = pc[:, :2] / pc[:, 2:3] * [intr.fx, intr.fy] + [intr.cx, intr.cy]
    return np.linalg.norm(proj - uv, axis=1)


def bundle_adjust(poses: list[FramePose], points: np.ndarray, ties: Observations, control: Observations,
                  intr: Intrinsics, huber_px: float, num_threads: int) -> AdjustResult:
    """Refine ``poses`` and tie ``points`` (map frame) against tie and constant-control observations (px)."""
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(_camera(intr))
    obs_index = np.zeros(len(ties.cam), int)
    ctl_index = np.zeros(len(control.cam), int)
    for i, pose in enumerate(poses):
        tie_sel = np.flatnonzero(ties.cam == i)
        ctl_sel = np.flatnonzero(control.cam == i)
        obs_index[tie_sel] = np.arange(len(tie_sel))
        ctl_index[ctl_sel] = len(tie_sel) + np.arange(len(ctl_sel))
        kp = np.vstack([ties.uv[tie_sel], control.uv[ctl_sel]]) + COLMAP_PIXEL_OFFSET
        image = pycolmap.Image(name=pose.name, keypoints=kp, camera_id=1, image_id=i + 1)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(pycolmap.Rotation3d(pose.R), pose.t))
    config = pycolmap.BundleAdjustmentConfig()
    for i in range(len(poses)):
        config.add_image(i + 1)
    config.set_constant_cam_intrinsics(1)
    order = np.argsort(ties.target, kind="stable")
    starts = np.searchsorted(ties.target[order], np.arange(len(points) + 1))
    point_ids = []
    for j in range(len(points)):
        sel = order[starts[j]:starts[j + 1]]
        track = pycolmap.Track()
        for k in sel:
            track.add_element(int(ties.cam[k]) + 1, int(obs_index[k]))
        point_ids.append(rec.add_point3D(points[j], track))
    for target in np.unique(control.target):
        sel = np.flatnonzero(control.target == target)
        if len(sel) < 2:
            continue  # Ceres needs two views even of a constant point
        track = pycolmap.Track()
        for q in sel:
            track.add_element(int(control.cam[q]) + 1, int(ctl_index[q]))
        config.add_constant_point(rec.add_point3D(control.xyz[sel[0]], track))
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length = opts.refine_principal_point = opts.refine_extra_params = False
    opts.print_summary = False
    opts.ceres.loss_function_type = pycolmap.LossFunctionType.HUBER
    opts.ceres.loss_function_scale = huber_px
    opts.ceres.solver_options.num_threads = num_threads
    opts.ceres.solver_options.max_num_iterations = 200
    log.info("bundle adjustment: %d frames, %d tie points, %d tie and %d control observations", len(poses),
             len(points), len(ties.cam), len(control.cam))
    summary = pycolmap.create_default_bundle_adjuster(opts, config, rec).solve()
    log.info("bundle adjustment: %s", str(getattr(summary, "termination_type", "done")))
    adjusted = []
    for i, pose in enumerate(poses):
        T = rec.image(i + 1).cam_from_world()
        R = np.asarray(T.rotation.matrix())
        adjusted.append(FramePose(pose.name, R, -R.T @ np.asarray(T.translation)))
    X = np.stack([rec.point3D(pid).xyz for pid in point_ids]) if point_ids else np.zeros((0, 3))
    return AdjustResult(adjusted, X, _residuals(adjusted, ties.cam, X[ties.target], ties.uv, intr),
                        _residuals(adjusted, control.cam, control.xyz, control.uv, intr))
