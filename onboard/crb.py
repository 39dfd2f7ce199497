"""Cramer-Rao bounds for crater-based pose estimation.

Measurement model: a matched crater with map centre c_i is observed in the rover frame at
z_i = R(heading)^T (c_i - t) + noise, noise ~ N(0, sigma_i^2 I). The Fisher information of the pose
(t_x, t_y, heading) from one crater is (1 / sigma_i^2) [[I, J z_i], [(J z_i)^T, |z_i|^2]] with J z_i the map-frame
derivative of R z_i by the heading.
"""
from __future__ import annotations

import numpy as np

from onboard.geometry import Pose, map_to_rover, rotation
from onboard.motion import MotionNoise


def fisher_information(pose: Pose, crater_xy_map: np.ndarray, sigma_m: float | np.ndarray) -> np.ndarray:
    """3x3 Fisher information (1/m^2, 1/(m rad), 1/rad^2) of (x, y, heading) from matched craters.

    ``crater_xy_map``: (n, 2) map-frame centres (m) of the matched craters; ``sigma_m``: scalar or (n,) 1-sigma
    isotropic position error of each match (detection and catalog errors combined, m).
    """
    xy = np.asarray(crater_xy_map, dtype=np.float64).reshape(-1, 2)
    w = np.broadcast_to(1.0 / np.asarray(sigma_m, dtype=np.float64) ** 2, (len(xy),))
    z = map_to_rover(pose, xy)
    r = rotation(pose.heading)
    dz = z @ np.array([[0.0, 1.0], [-1.0, 0.0]]) @ r.T  # d(R z)/d(heading) = R [-z_y, z_x]
    info = np.zeros((3, 3))
    info[0, 0] = info[1, 1] = w.sum()
    info[:2, 2] = info[2, :2] = (w[:, None] * dz).sum(axis=0)
    info[2, 2] = float((w * (z**2).sum(axis=1)).sum())
    return info


def crb(pose: Pose, crater_xy_map: np.ndarray, sigma_m: float | np.ndarray,
        prior_cov: np.ndarray | None = None) -> np.ndarray:
    """Cramer-Rao lower bound (3x3 covariance: m^2, m^2, rad^2) of the pose from one set of matched craters.

    ``prior_cov`` (3x3) adds a Gaussian prior's information; without it fewer than two craters give an
    unbounded (inf) result.
    """
    info = fisher_information(pose, crater_xy_map, sigma_m)
    if prior_cov is not None:
        info = info + np.linalg.inv(prior_cov)
    if np.linalg.cond(info) > 1e12:
        return np.full((3, 3), np.inf)
    return np.linalg.inv(info)


class PosteriorCRB:
    """Recursive posterior Cramer-Rao bound of a traverse (information filter evaluated on the true poses).

    ``predict`` adds the odometry noise of an increment, ``update`` the information of the craters matched at the
    true pose; ``cov`` is the current bound (m^2, m^2, rad^2).
    """

    def __init__(self, prior_cov: np.ndarray, motion: MotionNoise) -> None:
        self.cov = np.array(prior_cov, dtype=np.float64)
        self._motion = motion

    def predict(self, true_pose: Pose, dx: float, dy: float, dheading: float) -> None:
        """Propagate the bound through the odometry increment taken from ``true_pose``."""
        _, self.cov = self._motion.propagate(true_pose.as_array(), self.cov, dx, dy, dheading)

    def update(self, true_pose: Pose, crater_xy_map: np.ndarray, sigma_m: float | np.ndarray) -> None:
        """Add the information of the craters (map frame, m) detected at ``true_pose``."""
        if len(crater_xy_map):
            self.cov = np.linalg.inv(np.linalg.inv(self.cov) + fisher_information(true_pose, crater_xy_map, sigma_m))
