"""Georegistration of the SfM model to the orbital map.

1. Pass 1: every ``pass1_stride``-th frame is posed directly on the orbital map (PnP on frame-to-orbital
   matches lifted to 3D with the DTM).
2. A robust similarity from the SfM points carrying that control brings the model into the map frame;
   each frame is then re-anchored rigidly to its nearest directly posed frame (removes the tilt that
   forward motion leaves weakly determined).
3. Pass 2: the other frames get control from matches inside their predicted footprint.
4. Bundle adjustment of all frames and tie points with the control points held fixed; a registration
   whose control residuals exceed ``max_control_rms_m`` is rejected, naming the frames.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import cv2
import numpy as np
import pycolmap
from tqdm import tqdm

from catalog.ortho.adjust import Observations, bundle_adjust
from catalog.ortho.cameras import FramePose, Intrinsics
from catalog.ortho.config import GeoregisterConfig
from catalog.ortho.features import COLMAP_PIXEL_OFFSET
from catalog.ortho.control import (Controls, OrbitalFeatures, absolute_pose, similarity_from_controls,
                                       windowed_controls)

log = logging.getLogger(__name__)


@dataclass
class Registration:
    """Map-frame poses and tie points of the registered frames, with the statistics the report shows."""

    poses: dict[str, FramePose]
    points: np.ndarray
    point_rms_px: np.ndarray
    reprojection_rms_px: float
    control_rms_px: dict[str, float]
    control_rms_m: dict[str, float]
    n_control: dict[str, int]
    pnp_frames: list[str] = field(default_factory=list)


def _model_poses(model: pycolmap.Reconstruction) -> dict[str, FramePose]:
    poses = {}
    for img in model.images.values():
        if img.has_pose:
            T = img.cam_from_world()
            R = np.asarray(T.rotation.matrix())
            poses[img.name] = FramePose(img.name, R, -R.T @ np.asarray(T.translation))
    return poses


def _tie_observations(model: pycolmap.Reconstruction, order: dict[int, int]) -> Observations:
    cam, uv, target = [], [], []
    for j, p in enumerate(model.points3D.values()):
        for el in p.track.elements:
            img = model.images[el.image_id]
            cam.append(order[el.image_id])
            uv.append(np.asarray(img.points2D[el.point2D_idx].xy) - COLMAP_PIXEL_OFFSET)
            target.append(j)
    return Observations(np.asarray(cam), np.asarray(uv), np.asarray(target))


def anchor_to_pnp(model_poses: dict[str, FramePose], pnp: dict[str, FramePose], names: list[str]) -> dict[str, FramePose]:
    """Initial map-frame poses: the PnP pose where a frame has one, else its model pose moved rigidly
    with the nearest (in frame order) PnP frame.

    Nearly pure forward motion over flat ground leaves the whole camera set free to tilt against the
    ground in SfM; anchoring each frame to a directly posed neighbour removes that tilt before adjustment.
    """
    anchors = [i for i, n in enumerate(names) if n in pnp]
    out = {}
    for i, name in enumerate(names):
        a = names[min(anchors, key=lambda j: abs(j - i))]
        src, dst = model_poses[a], pnp[a]
        R_w = dst.R.T @ src.R                      # world rotation taking the model pose onto the PnP pose
        pose = model_poses[name]
        out[name] = FramePose(name, pose.R @ R_w.T, R_w @ (pose.C - src.C) + dst.C)
    return out


def triangulate_midpoint(poses: list[FramePose], obs: Observations, K: np.ndarray) -> np.ndarray:
    """Least-squares ray intersection (m) of every tie point from its observations and the given poses."""
    rays = np.column_stack([(obs.uv[:, 0] - K[0, 2]) / K[0, 0], (obs.uv[:, 1] - K[1, 2]) / K[1, 1],
                            np.ones(len(obs.uv))])
    R = np.stack([p.R for p in poses])[obs.cam]
    C = np.stack([p.C for p in poses])[obs.cam]
    d = np.einsum("nji,nj->ni", R, rays)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    P = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    n_pt = int(obs.target.max()) + 1
    A = np.zeros((n_pt, 3, 3))
    b = np.zeros((n_pt, 3))
    np.add.at(A, obs.target, P)
    np.add.at(b, obs.target, np.einsum("nij,nj->ni", P, C))
    return np.linalg.solve(A + 1e-9 * np.eye(3)[None], b[:, :, None])[:, :, 0]


def georegister(model: pycolmap.Reconstruction, features: dict[str, tuple[np.ndarray, np.ndarray]],
                orb: OrbitalFeatures, intr: Intrinsics, cfg: GeoregisterConfig, seed: int,
                num_threads: int) -> Registration:
    """Bring ``model`` into the map frame with orbital ground control and adjust it.

    Raises ValueError naming the frames when no frame matches the orbital map or when the adjusted
    control residuals exceed ``cfg.max_control_rms_m``.
    """
    cv2.setRNGSeed(seed)
    names = sorted(img.name for img in model.images.values() if img.has_pose)
    pnp: dict[str, FramePose] = {}
    pass1: dict[str, Controls] = {}
    strided = names[::max(cfg.pass1_stride, 1)]
    for candidates in (strided, [n for n in names if n not in strided]):
        for name in tqdm(candidates, desc="orbital matching (pass 1)", leave=False):
            kp, desc = features[name]
            pose, ctl = absolute_pose(kp, desc, orb, intr, cfg)
            if pose is not None:
                pnp[name], pass1[name] = pose, ctl
        if pass1:
            break
    if not pass1:
        raise ValueError(f"orbital map: none of the {len(names)} reconstructed frames matched the orbital image "
                         f"with >= {cfg.min_control_inliers} consistent points ({names[0]} ... {names[-1]}); "
                         "is it the right site?")
    log.info("pass 1: %d frames posed directly on the orbital map: %s", len(pass1), ", ".join(sorted(pass1)))
    model.transform(similarity_from_controls(model, pass1, cfg, seed))
    predicted = anchor_to_pnp(_model_poses(model), pnp, names)

    controls = dict(pass1)
    for name in tqdm([n for n in names if n not in pass1], desc="orbital matching (pass 2)", leave=False):
        kp, desc = features[name]
        ctl = windowed_controls(kp, desc, predicted[name], orb, intr, cfg, cfg.window_gate_px)
        if len(ctl.kp_idx) >= cfg.min_control_inliers:
            controls[name] = ctl
    log.info("ground control in %d of %d frames (%d from pass 2)", len(controls), len(names),
             len(controls) - len(pass1))

    image_ids = sorted((i for i in model.images if model.images[i].name in predicted),
                       key=lambda i: model.images[i].name)
    order = {iid: k for k, iid in enumerate(image_ids)}
    index = {model.images[iid].name: k for iid, k in order.items()}
    ties = _tie_observations(model, order)
    init = [predicted[model.images[iid].name] for iid in image_ids]
    points = triangulate_midpoint(init, ties, intr.K)
    ctl_names = sorted(controls)
    control = Observations(np.concatenate([np.full(len(controls[n].uv), index[n]) for n in ctl_names]),
                           np.concatenate([controls[n].uv for n in ctl_names]),
                           np.concatenate([controls[n].orb_idx for n in ctl_names]),
                           xyz=np.concatenate([controls[n].xyz for n in ctl_names]))
    result = bundle_adjust(init, points, ties, control, intr, cfg.control_sigma_px, num_threads)

    poses = {p.name: p for p in result.poses}
    depth = np.array([(control.xyz[q] - result.poses[c].C) @ result.poses[c].R[2] for q, c in
                      enumerate(control.cam)])
    res_px = result.control_residual_px
    res_m = res_px * depth / intr.fx
    inlier = res_px < cfg.control_outlier_sigma * cfg.control_sigma_px
    rms_px, rms_m, n_ctl = {}, {}, {}
    for n in ctl_names:
        sel = (control.cam == index[n]) & inlier
        n_ctl[n] = int(sel.sum())
        if sel.any():
            rms_px[n] = float(np.sqrt(np.mean(res_px[sel] ** 2)))
            rms_m[n] = float(np.sqrt(np.mean(res_m[sel] ** 2)))
    bad = sorted(n for n, v in rms_m.items() if v > cfg.max_control_rms_m)
    if bad or not rms_m:
        raise ValueError(f"georegistration rejected: control residual RMS above {cfg.max_control_rms_m} m "
                         f"in frames {', '.join(bad) or ', '.join(ctl_names)}")
    per_point = np.zeros(len(points))
    np.add.at(per_point, ties.target, result.tie_residual_px ** 2)
    per_point = np.sqrt(per_point / np.maximum(np.bincount(ties.target, minlength=len(points)), 1))
    return Registration(poses, result.points, per_point,
                        float(np.sqrt(np.mean(result.tie_residual_px ** 2))), rms_px, rms_m, n_ctl,
                        sorted(pass1))
