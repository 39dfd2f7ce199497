"""Planar rover geometry: poses, frame changes between the rover and the map frame, odometry composition.

Map frame: metres, x east, y north. Rover frame: metres, x forward, y left. Heading: radians, counter-clockwise
from map +x to rover +x.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Pose:
    """Rover pose in the map frame: ``x``, ``y`` in metres, ``heading`` in radians (CCW from map +x)."""

    x: float
    y: float
    heading: float

    def as_array(self) -> np.ndarray:
        """The pose as a float64 array ``[x_m, y_m, heading_rad]``."""
        return np.array([self.x, self.y, self.heading], dtype=np.float64)

    @classmethod
    def from_array(cls, a: np.ndarray) -> Pose:
        """Pose from ``[x_m, y_m, heading_rad]``; the heading is wrapped to [-pi, pi)."""
        return cls(float(a[0]), float(a[1]), float(wrap_angle(a[2])))


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Wrap angles (radians) to [-pi, pi)."""
    a = np.asarray(a, dtype=np.float64)
    w = a - (2.0 * np.pi) * np.floor((a + np.pi) * (0.5 / np.pi))   # floor is vectorised, float modulo is not
    return float(w) if w.ndim == 0 else w


def rotation(heading: float) -> np.ndarray:
    """2x2 rotation matrix taking rover-frame vectors to map-frame vectors for ``heading`` (rad)."""
    c, s = np.cos(heading), np.sin(heading)
    return np.array([[c, -s], [s, c]])


def rover_to_map(pose: Pose, xy: np.ndarray) -> np.ndarray:
    """Rover-frame points ``xy`` (n, 2) [x forward, y left, metres] to map-frame points (n, 2) [x east, y north]."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    return xy @ rotation(pose.heading).T + np.array([pose.x, pose.y])


def map_to_rover(pose: Pose, xy_map: np.ndarray) -> np.ndarray:
    """Map-frame points ``xy_map`` (n, 2) in metres to rover-frame points (n, 2) [x forward, y left]."""
    xy_map = np.asarray(xy_map, dtype=np.float64).reshape(-1, 2)
    return (xy_map - np.array([pose.x, pose.y])) @ rotation(pose.heading)


def compose(pose: Pose, dx: float, dy: float, dheading: float) -> Pose:
    """Apply an odometry increment ``dx`` forward, ``dy`` left (metres, rover frame) and ``dheading`` (rad).

    The translation is expressed in the rover frame at ``pose`` (before the turn), as wheel odometry reports it.
    """
    c, s = np.cos(pose.heading), np.sin(pose.heading)
    return Pose(pose.x + c * dx - s * dy, pose.y + s * dx + c * dy, float(wrap_angle(pose.heading + dheading)))
