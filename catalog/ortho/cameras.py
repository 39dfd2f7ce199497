"""Descent frames on disk, pinhole intrinsics and the ``cameras.json`` pose layout.

Poses follow docs/ARCHITECTURE.md: ``q_world_to_cam`` = [w, x, y, z] rotates map-frame vectors into the
OpenCV camera frame (x right, y down, z forward) and ``center_m`` is the camera centre in the map frame.
Pixel coordinates here are OpenCV's (the centre of the top-left pixel is (0, 0)).
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from catalog.atomic import write_text_atomic

FRAME_PATTERNS = ("*.png", "*.PNG", "*.tif", "*.jpg")


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels (OpenCV pixel convention), image size in pixels."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    @property
    def K(self) -> np.ndarray:
        """3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def to_dict(self) -> dict:
        """JSON-ready dict (fx, fy, cx, cy, width, height)."""
        return asdict(self)


@dataclass
class FramePose:
    """One frame's pose in the map frame: rotation R (world->camera, 3x3) and centre C (m)."""

    name: str
    R: np.ndarray
    C: np.ndarray

    @property
    def t(self) -> np.ndarray:
        """Translation of x_cam = R x_world + t."""
        return -self.R @ self.C

    def project(self, K: np.ndarray, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Project map points (N, 3) to pixels (N, 2); also returns depth along the optical axis (m)."""
        cam = (np.asarray(xyz, float) - self.C) @ self.R.T
        z = cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = (cam[:, :2] / z[:, None]) * np.array([K[0, 0], K[1, 1]]) + np.array([K[0, 2], K[1, 2]])
        return uv, z


def quat_wxyz_from_matrix(R: np.ndarray) -> list[float]:
    """Rotation matrix -> unit quaternion [w, x, y, z] with w >= 0."""
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    q = np.array([w, x, y, z])
    return (q if w >= 0 else -q).tolist()


def matrix_from_quat_wxyz(q: list[float] | np.ndarray) -> np.ndarray:
    """Unit quaternion [w, x, y, z] -> 3x3 rotation matrix."""
    w, x, y, z = np.asarray(q, float)
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def list_frames(frames_dir: Path) -> list[Path]:
    """Sorted frame image paths in ``frames_dir``; ValueError when there are fewer than two."""
    frames_dir = Path(frames_dir)
    if not frames_dir.is_dir():
        raise FileNotFoundError(f"{frames_dir}: frames directory not found")
    paths = sorted({p for pattern in FRAME_PATTERNS for p in frames_dir.glob(pattern)})
    if len(paths) < 2:
        raise ValueError(f"{frames_dir}: need at least 2 frame images (*.png), found {len(paths)}")
    return paths


def read_intrinsics(frames_dir: Path) -> Intrinsics:
    """Known intrinsics from ``frames_dir/cameras.json`` (top-level "intrinsics" or the first frame's)."""
    path = Path(frames_dir) / "cameras.json"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: camera intrinsics file not found (needs fx, fy, cx, cy, width, height)")
    doc = json.loads(path.read_text())
    intr = doc.get("intrinsics") or (doc.get("frames") or [{}])[0].get("intrinsics")
    try:
        return Intrinsics(float(intr["fx"]), float(intr["fy"]), float(intr["cx"]), float(intr["cy"]),
                          int(intr["width"]), int(intr["height"]))
    except (TypeError, KeyError) as exc:
        raise ValueError(f"{path}: intrinsics missing or incomplete ({exc})") from None


def read_poses(cameras_json: Path) -> dict[str, FramePose]:
    """Poses by frame name from a ``cameras.json`` (ours or the simulator's truth); unregistered ones skipped."""
    doc = json.loads(Path(cameras_json).read_text())
    poses = {}
    for f in doc["frames"]:
        if f.get("registered", True) and f.get("center_m") is not None:
            poses[f["name"]] = FramePose(f["name"], matrix_from_quat_wxyz(f["q_world_to_cam"]),
                                         np.asarray(f["center_m"], float))
    return poses


def write_cameras_json(path: Path, names: list[str], poses: dict[str, FramePose], intrinsics: Intrinsics) -> None:
    """Write ``{"intrinsics": ..., "frames": [...]}`` with every frame, ``registered`` false where unposed."""
    frames = []
    for name in names:
        pose = poses.get(name)
        entry = {"name": name, "registered": pose is not None, "intrinsics": intrinsics.to_dict()}
        if pose is not None:
            entry["center_m"] = [float(v) for v in pose.C]
            entry["q_world_to_cam"] = quat_wxyz_from_matrix(pose.R)
        frames.append(entry)
    write_text_atomic(path, json.dumps({"intrinsics": intrinsics.to_dict(), "frames": frames}, indent=1))
