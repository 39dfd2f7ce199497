"""Odometry error model shared by the estimators: sampling for particles, Jacobians for Gaussian filters."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from onboard.geometry import wrap_angle


@dataclass(frozen=True)
class MotionNoise:
    """1-sigma odometry errors of one increment (dx forward, dy left, dheading) in the rover frame.

    translation_rel: forward and lateral error as a fraction of the distance driven (0.02 = 2 %).
    heading_per_m: heading error per metre driven (rad/m). heading_rel: error as a fraction of the turn.
    floor_m, floor_rad: minimum errors of any increment, keeping the noise positive when standing still.
    """

    translation_rel: float = 0.02
    heading_per_m: float = 0.0005
    heading_rel: float = 0.02
    floor_m: float = 1e-3
    floor_rad: float = 1e-4

    def sigmas(self, dx: float, dy: float, dheading: float) -> np.ndarray:
        """1-sigma errors (m, m, rad) of the increment."""
        dist = float(np.hypot(dx, dy))
        s_t = self.floor_m + self.translation_rel * dist
        s_h = self.floor_rad + self.heading_per_m * dist + self.heading_rel * abs(dheading)
        return np.array([s_t, s_t, s_h])

    def sample(self, states: np.ndarray, dx: float, dy: float, dheading: float, rng: np.random.Generator) -> None:
        """Move the (n, 3) states [x_m, y_m, heading_rad] in place by noisy copies of the increment.

        Fastest with column-contiguous states (Fortran order). The headings' cosines and sines are taken in float32
        (an error below 1e-7 of the step, sub-micrometre for any increment).
        """
        noise = rng.standard_normal((3, len(states))) * self.sigmas(dx, dy, dheading)[:, None]
        noise[0] += dx
        noise[1] += dy
        h32 = states[:, 2].astype(np.float32)
        c, s = np.cos(h32), np.sin(h32)
        states[:, 0] += c * noise[0] - s * noise[1]
        states[:, 1] += s * noise[0] + c * noise[1]
        states[:, 2] = wrap_angle(states[:, 2] + dheading + noise[2])

    def propagate(self, mean: np.ndarray, cov: np.ndarray, dx: float, dy: float, dheading: float
                  ) -> tuple[np.ndarray, np.ndarray]:
        """First-order propagation of a Gaussian pose (mean [m, m, rad], 3x3 cov) through the increment."""
        c, s = np.cos(mean[2]), np.sin(mean[2])
        f = np.array([[1.0, 0.0, -s * dx - c * dy], [0.0, 1.0, c * dx - s * dy], [0.0, 0.0, 1.0]])
        g = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        q = np.diag(self.sigmas(dx, dy, dheading) ** 2)
        new = np.array([mean[0] + c * dx - s * dy, mean[1] + s * dx + c * dy, wrap_angle(mean[2] + dheading)])
        return new, f @ cov @ f.T + g @ q @ g.T
