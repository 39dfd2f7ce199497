"""Catalog-driven pointing of a narrow sensor: turn the stereo mast towards the craters the map predicts.

A PCAM-like stereo pair sees a ~20 deg wedge of ground, which on a typical site holds well under one catalog
crater; a rover that only looks ahead then drives blind past the craters beside its route. Before each frame the
rover knows its predicted pose (last estimate + this step's odometry, with its uncertainty) and the loaded
catalog, so it can pick the mast pan whose view is expected to yield the most crater detections: prior-guided
perception, the seed paper's key finding, applied to where the camera looks and not only to what the detector
fits.

Expected detections of a view = sum over catalog craters of P(in view) x P(detected) x a revisit discount:

- P(in view): the crater's centre falls inside the horizontal field of view widened by half the crater's angular
  radius (enough of the bowl to fit), for a Gaussian bearing error of sqrt(heading var + position var / range^2)
  about the predicted bearing, at least ``min_bearing_sigma_deg`` (pointing and catalog errors; it also makes a
  centred view score above one with the crater at its edge);
- P(detected): 0 below ``min_diameter_m``; else 1 while the near rim lies within the detector's full reach for the
  crater's size (``reach_per_diameter`` x D, at most ``max_near_rim_m``), falling linearly to 0 at twice that;
- a revisit discount: a crater that was in the chosen view of the k previous frames in a row counts
  ``revisit_weight`` ** k. Its next sighting adds less than a new crater's first (the catalog error is shared by
  all sightings of one crater), and a crater looked for again and again without being found is likely not where
  the belief puts it, or not detectable: the mast moves on.

Measured in closed loop (docs/benchmarks/onboard.md, round 6): far more frames with a detection and half the
median error on routes whose craters lie beside them, but a worse whole-traverse 3-sigma on held-out drives: a
wrong belief turns the camera to where it predicts craters, and prior-guided fits there confirm it. So the
traverse default is a fixed -30 / 0 / 30 deg panorama at every step, which does not depend on the belief
(``pipelines.traverse --stereo-pointing catalog`` turns this pointing on).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import ndtr

from onboard.crater_map import CraterMap
from onboard.geometry import Pose, map_to_rover, wrap_angle


@dataclass(frozen=True)
class PointingConfig:
    """Where the mast may look and which catalog craters it expects to detect (metres, degrees).

    pans_deg: candidate mast pans (CCW from the rover's +x); the best-scoring one is chosen, ties going to the pan
        closest to ahead (0).
    half_fov_deg: horizontal half field of view of the sensor (9.85 for the PCAM-like 19.7 deg pair).
    min_range_m: crater centres closer than this to the mast are not counted (the PCAM-like pair's ground
        footprint starts ~5 m out: 1.5 m mast, 10 deg tilt, 14.5 deg vertical view).
    min_diameter_m / reach_per_diameter / max_near_rim_m: the detector's reach. From the stereo KPP table
        (docs/benchmarks/onboard.md; prior-guided Pd): 5 m craters are found out to a near-rim range of ~10 m
        and rarely at 15, 10-15 m craters to ~15 m and rarely at 20; catalog craters below ~4 m are rarely found.
    revisit_weight: discount per consecutive frame a crater has been in the chosen view.
    min_bearing_sigma_deg: floor on the 1-sigma bearing error of a predicted crater.
    """

    pans_deg: tuple[float, ...] = (-60.0, -45.0, -30.0, -15.0, 0.0, 15.0, 30.0, 45.0, 60.0)
    half_fov_deg: float = 9.85
    min_range_m: float = 4.0
    min_diameter_m: float = 4.0
    reach_per_diameter: float = 2.0
    max_near_rim_m: float = 15.0
    revisit_weight: float = 0.5
    min_bearing_sigma_deg: float = 3.0

    def __post_init__(self) -> None:
        if not self.pans_deg or not all(-180.0 <= p <= 180.0 for p in self.pans_deg):
            raise ValueError(f"pans_deg: need at least one pan in [-180, 180] deg, got {self.pans_deg!r}")
        if not 0.0 < self.half_fov_deg < 90.0:
            raise ValueError(f"half_fov_deg: need (0, 90), got {self.half_fov_deg}")
        if not (self.min_range_m >= 0 and self.reach_per_diameter > 0 and self.max_near_rim_m > 0):
            raise ValueError("min_range_m must be >= 0, reach_per_diameter and max_near_rim_m > 0")
        if not 0.0 <= self.revisit_weight <= 1.0:
            raise ValueError(f"revisit_weight: need [0, 1], got {self.revisit_weight}")
        if not self.min_bearing_sigma_deg > 0:
            raise ValueError(f"min_bearing_sigma_deg: need > 0, got {self.min_bearing_sigma_deg}")

    @property
    def max_near_rim_reach_m(self) -> float:
        """Farthest near rim that can count (m): twice the largest full reach (P(detected) falls to 0 there)."""
        return 2.0 * self.max_near_rim_m


@dataclass(frozen=True)
class Reachable:
    """Catalog craters the detector could find from the predicted pose, whatever the pan: indices into the
    catalog, bearings from the rover's +x (rad), ranges (m), angular radii (rad) and P(detected) when in view."""

    idx: np.ndarray
    bearing: np.ndarray
    range_m: np.ndarray
    angular_radius: np.ndarray
    p_detect: np.ndarray


def reachable(cmap: CraterMap, pose: Pose, config: PointingConfig) -> Reachable:
    """The catalog craters (map frame) that the detector may find from ``pose`` (P(detected) > 0, see
    ``PointingConfig``)."""
    idx = cmap.query_radius(pose.x, pose.y, config.max_near_rim_reach_m + 0.5 * float(cmap.diameter.max(initial=0.0)))
    d = cmap.diameter[idx]
    rel = map_to_rover(pose, cmap.xy[idx])
    rng = np.hypot(rel[:, 0], rel[:, 1])
    reach = np.minimum(config.reach_per_diameter * d, config.max_near_rim_m)
    p_detect = np.clip(2.0 - (rng - 0.5 * d) / reach, 0.0, 1.0)
    keep = (d >= config.min_diameter_m) & (rng >= config.min_range_m) & (p_detect > 0)
    return Reachable(idx[keep], np.arctan2(rel[keep, 1], rel[keep, 0]), rng[keep],
                     np.arcsin(np.clip(0.5 * d[keep] / rng[keep], 0.0, 1.0)), p_detect[keep])


def in_view_probability(craters: Reachable, pan_rad: float, half_fov_rad: float, position_sigma_m: float,
                        heading_sigma_rad: float, min_sigma_rad: float) -> np.ndarray:
    """P(in view) of each reachable crater with the mast at ``pan_rad``: its bearing, Gaussian with the pose's
    1-sigma errors (m, rad; at least ``min_sigma_rad``), lies within the field of view widened by half the
    crater's angular radius."""
    off = np.abs(wrap_angle(craters.bearing - pan_rad))
    sigma = np.maximum(np.sqrt(heading_sigma_rad ** 2 + (position_sigma_m / craters.range_m) ** 2), min_sigma_rad)
    edge = half_fov_rad + 0.5 * craters.angular_radius
    return ndtr((edge - off) / sigma) - ndtr((-edge - off) / sigma)


class MastPointer:
    """Chooses the mast pan frame by frame (``PointingConfig``) and remembers for how many frames in a row each
    crater has been in the chosen view."""

    def __init__(self, config: PointingConfig = PointingConfig()) -> None:
        self.config = config
        self._looks: dict[int, int] = {}      # catalog id -> consecutive frames in the chosen view

    def _scored(self, cmap: CraterMap, pose: Pose, position_sigma_m: float, heading_sigma_rad: float
                ) -> tuple[Reachable, np.ndarray, np.ndarray]:
        """The reachable craters, P(in view) of each for every candidate pan (n_pans, n_craters) and the pans'
        scores (n_pans,)."""
        craters = reachable(cmap, pose, self.config)
        half = float(np.radians(self.config.half_fov_deg))
        floor = float(np.radians(self.config.min_bearing_sigma_deg))
        prob = np.array([in_view_probability(craters, float(np.radians(p)), half, position_sigma_m,
                                             heading_sigma_rad, floor) for p in self.config.pans_deg])
        prob = prob.reshape(len(self.config.pans_deg), len(craters.idx))
        discount = np.array([self.config.revisit_weight ** self._looks.get(int(i), 0) for i in cmap.ids[craters.idx]])
        return craters, prob, prob @ (craters.p_detect * discount).reshape(-1)

    def scores(self, cmap: CraterMap, pose: Pose, position_sigma_m: float = 0.0,
               heading_sigma_rad: float = 0.0) -> np.ndarray:
        """Expected detections of every candidate pan (``config.pans_deg`` order) at the predicted ``pose`` (map
        frame) with its 1-sigma position (m) and heading (rad) errors."""
        return self._scored(cmap, pose, position_sigma_m, heading_sigma_rad)[2]

    def choose(self, cmap: CraterMap, pose: Pose, position_sigma_m: float = 0.0,
               heading_sigma_rad: float = 0.0) -> float:
        """The pan (deg, CCW from rover +x) for the next frame at the predicted ``pose``: the most expected
        detections (``scores``), ties to the pan nearest ahead; 0 when no catalog crater is in reach. The craters
        that the chosen view most likely holds (P(in view) >= 0.5) count one more consecutive look."""
        pans = np.asarray(self.config.pans_deg, float)
        craters, prob, score = self._scored(cmap, pose, position_sigma_m, heading_sigma_rad)
        if score.max() <= 1e-9:
            self._looks = {}
            return 0.0
        best = np.flatnonzero(score >= score.max() - 1e-9)
        k = int(best[np.argmin(np.abs(pans[best]))])
        self._looks = {int(i): self._looks.get(int(i), 0) + 1 for i in cmap.ids[craters.idx[prob[k] >= 0.5]]}
        return float(pans[k])
