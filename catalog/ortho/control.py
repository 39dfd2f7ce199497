"""Ground control from the orbital map: frame-to-orbital SIFT matches lifted to 3D with the orbital DTM.

Pass 1 matches a frame against the whole orbital image and keeps it when its matches admit an absolute
pose (PnP + RANSAC).  The controls that land on triangulated SfM points give a robust similarity
(reconstruction -> map).  Pass 2 re-matches the frames that pass 1 could not pose against only the
orbital keypoints inside their predicted footprint and keeps the matches that reproject near the
predicted pose, which extends control to frames that see little of the orbital map's texture.
"""
from __future__ import annotations

import logging
from dataclasses import dataclass, field

import cv2
import numpy as np
import pycolmap

from catalog.ortho.cameras import FramePose, Intrinsics
from catalog.ortho.config import GeoregisterConfig
from catalog.ortho.features import COLMAP_PIXEL_OFFSET, cap_features
from catalog.ortho.rasters import GeoRaster

log = logging.getLogger(__name__)

# version of what orbital_features returns; part of the cache stamp so a change invalidates cached features
ORBITAL_FEATURES_VERSION = 2


@dataclass
class OrbitalFeatures:
    """SIFT keypoints of the orbital image as map points (x, y, z in m) and L2-normalised descriptors."""

    xyz: np.ndarray
    descriptors: np.ndarray
    _index: cv2.FlannBasedMatcher | None = field(default=None, init=False, repr=False)

    def matcher(self) -> cv2.FlannBasedMatcher:
        """FLANN kd-tree matcher over all orbital descriptors, built once."""
        if self._index is None:
            self._index = _flann()
            self._index.add([self.descriptors])
            self._index.train()
        return self._index


@dataclass
class Controls:
    """Ground control of one frame: keypoint indices, their pixels (OpenCV), the matched orbital keypoint
    indices and their map points (m)."""

    kp_idx: np.ndarray
    uv: np.ndarray
    orb_idx: np.ndarray
    xyz: np.ndarray


def _normalise(desc: np.ndarray) -> np.ndarray:
    d = np.asarray(desc, np.float32)
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)


def orbital_features(orbital: GeoRaster, dtm: GeoRaster, cfg: GeoregisterConfig, num_threads: int) -> OrbitalFeatures:
    """SIFT on the orbital ortho-image; keypoints lifted to the map frame with the DTM (NaN heights dropped)."""
    img = orbital.data.astype(np.float32)
    finite = np.isfinite(img)
    lo, hi = np.percentile(img[finite], [0.5, 99.5])
    img = np.where(finite, (img - lo) / max(hi - lo, 1e-9), 0.0).clip(0, 1).astype(np.float32)
    opts = pycolmap.FeatureExtractionOptions()
    opts.num_threads = num_threads
    opts.max_image_size = max(img.shape)
    opts.sift.max_num_features = cfg.orbital_max_features
    kp, desc = pycolmap.Sift(opts, device=pycolmap.Device.cpu).extract(np.ascontiguousarray(img))
    kp, desc = cap_features(kp, desc, kp[:, 2], cfg.orbital_max_features)
    x, y = orbital.colrow_to_xy(kp[:, 0] - COLMAP_PIXEL_OFFSET, kp[:, 1] - COLMAP_PIXEL_OFFSET)
    z = dtm.sample(x, y)
    ok = np.isfinite(z)
    log.info("orbital map: %d SIFT keypoints with DTM height", int(ok.sum()))
    return OrbitalFeatures(np.column_stack([x, y, z])[ok], _normalise(desc[ok]))


def _flann() -> cv2.FlannBasedMatcher:
    return cv2.FlannBasedMatcher({"algorithm": 1, "trees": 4}, {"checks": 64})


def _ratio_matches(query: np.ndarray, train: np.ndarray | cv2.FlannBasedMatcher,
                   ratio: float) -> tuple[np.ndarray, np.ndarray]:
    """Indices (query, train) of Lowe-ratio-test matches (FLANN kd-tree on L2-normalised SIFT);
    ``train`` is a descriptor array or a trained matcher."""
    if len(query) == 0 or (isinstance(train, np.ndarray) and len(train) < 2):
        return np.zeros(0, int), np.zeros(0, int)
    if isinstance(train, np.ndarray):
        knn = _flann().knnMatch(query, train, k=2)
    else:
        knn = train.knnMatch(query, k=2)
    pairs = [(m.queryIdx, m.trainIdx) for m, n in (p for p in knn if len(p) == 2) if m.distance < ratio * n.distance]
    if not pairs:
        return np.zeros(0, int), np.zeros(0, int)
    q, t = np.array(pairs).T
    return q, t


def absolute_pose(kp: np.ndarray, desc: np.ndarray, orb: OrbitalFeatures, intr: Intrinsics,
                  cfg: GeoregisterConfig) -> tuple[FramePose | None, Controls]:
    """Pass 1: match a frame against the whole orbital map and solve its pose by PnP + RANSAC.

    Returns (None, empty controls) when fewer than ``cfg.min_control_inliers`` matches agree on a pose.
    """
    q, t = _ratio_matches(_normalise(desc), orb.matcher(), cfg.match_ratio)
    empty = Controls(np.zeros(0, int), np.zeros((0, 2)), np.zeros(0, int), np.zeros((0, 3)))
    if len(q) < cfg.min_control_inliers:
        return None, empty
    ok, rvec, tvec, inl = cv2.solvePnPRansac(orb.xyz[t], kp[q].astype(np.float64), intr.K, None,
                                             reprojectionError=cfg.pnp_reprojection_px, iterationsCount=2000,
                                             confidence=0.9999, flags=cv2.SOLVEPNP_EPNP)
    if not ok or inl is None or len(inl) < cfg.min_control_inliers:
        return None, empty
    inl = inl[:, 0]
    R = cv2.Rodrigues(rvec)[0]
    pose = FramePose("", R, (-R.T @ tvec).ravel())
    return pose, Controls(q[inl], kp[q[inl]], t[inl], orb.xyz[t[inl]])


def windowed_controls(kp: np.ndarray, desc: np.ndarray, pose: FramePose, orb: OrbitalFeatures, intr: Intrinsics,
                      cfg: GeoregisterConfig, gate_px: float) -> Controls:
    """Pass 2: match against orbital keypoints inside the frame's predicted view; keep matches within ``gate_px``."""
    uv, depth = pose.project(intr.K, orb.xyz)
    margin = 0.1 * intr.width
    inside = ((depth > 0) & (uv[:, 0] > -margin) & (uv[:, 0] < intr.width + margin)
              & (uv[:, 1] > -margin) & (uv[:, 1] < intr.height + margin))
    idx = np.flatnonzero(inside)
    q, t = _ratio_matches(_normalise(desc), orb.descriptors[idx], cfg.match_ratio)
    t = idx[t]
    keep = np.linalg.norm(kp[q] - uv[t], axis=1) < gate_px
    return Controls(q[keep], kp[q[keep]], t[keep], orb.xyz[t[keep]])


def similarity_from_controls(model: pycolmap.Reconstruction, controls: dict[str, Controls],
                             cfg: GeoregisterConfig, seed: int) -> pycolmap.Sim3d:
    """Robust similarity map_from_model from SfM points that carry ground control.

    Raises ValueError when fewer than 10 control matches fall on triangulated points.
    """
    src, tgt = [], []
    by_name = {img.name: img for img in model.images.values()}
    for name, c in controls.items():
        img = by_name[name]
        for k, xyz in zip(c.kp_idx, c.xyz):
            p2d = img.points2D[int(k)]
            if p2d.has_point3D():
                src.append(model.points3D[p2d.point3D_id].xyz)
                tgt.append(xyz)
    if len(src) < 10:
        raise ValueError(f"ground control: only {len(src)} orbital matches fall on reconstructed points "
                         f"(frames with control: {', '.join(sorted(controls)) or 'none'})")
    opts = pycolmap.RANSACOptions()
    opts.max_error = cfg.sim3_max_error_m
    opts.random_seed = seed
    sim = pycolmap.estimate_sim3d_robust(np.asarray(src, float), np.asarray(tgt, float), opts)
    if sim is None:
        raise ValueError("ground control: no consistent similarity between the reconstruction and the orbital map")
    sim = sim["tgt_from_src"] if isinstance(sim, dict) else sim
    log.info("similarity model->map from %d control points: scale %.4f", len(src), sim.scale)
    return sim
