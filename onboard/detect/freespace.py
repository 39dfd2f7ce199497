"""Free-space evidence: where a sensor ray passed below the local ground, the terrain there must be lower.

The interior of a crater seen from outside is mostly hidden behind its near rim, so it yields few points, but
every ray that flew over it to the far wall proves that the terrain under its path lies below the ray. Samples
along the rays (between the sensor and each return) that lie clearly below the local ground become one-sided
constraints: upper bounds on the terrain height, used both to propose candidates and in the crater fit.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from onboard.detect.ground import GroundModel


@dataclass(frozen=True)
class FreeSpaceConfig:
    """Parameters of the free-space samples.

    fractions: positions along each ray (fraction of the sensor-to-return vector) that are sampled.
    min_drop_m: a sample is kept when the ray is at least this far below the local ground there.
    max_samples: larger sets are thinned by a regular stride (speed).
    """

    fractions: tuple[float, ...] = (0.6, 0.75, 0.9)
    min_drop_m: float = 0.2
    max_samples: int = 6000


def free_space_samples(points: np.ndarray, sensor: np.ndarray, ground: GroundModel,
                       config: FreeSpaceConfig = FreeSpaceConfig()) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray samples below the ground: (x, y, dz) with dz < 0 the ray height above the local ground (m).

    ``points`` (N, 3) and ``sensor`` (3,) are in the rover frame (m); returns empty arrays when none qualify.
    """
    if len(points) == 0:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    f = np.asarray(config.fractions)[:, None, None]
    samples = (sensor + f * (points - sensor)).reshape(-1, 3)
    dz = samples[:, 2] - ground.height_at(samples[:, 0], samples[:, 1])
    keep = np.flatnonzero(dz < -config.min_drop_m)
    keep = keep[::max(1, int(np.ceil(len(keep) / config.max_samples)))]
    return samples[keep, 0], samples[keep, 1], dz[keep]
