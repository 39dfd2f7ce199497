"""Catalog-driven mast pointing: the stereo mast turns to the catalog craters the rover can detect."""
from __future__ import annotations

import numpy as np
import pytest

from onboard import CraterMap, Pose
from onboard.geometry import rover_to_map
from onboard.pointing import MastPointer, PointingConfig, in_view_probability, reachable

POSE = Pose(200.0, -50.0, np.radians(70.0))


def _catalog(rover_xy: list[tuple[float, float]], diameter: float = 6.0) -> CraterMap:
    xy = rover_to_map(POSE, np.array(rover_xy, float))
    return CraterMap(xy[:, 0], xy[:, 1], [diameter] * len(rover_xy), ids=np.arange(len(rover_xy)) + 10)


def _at_bearing(deg: float, rng: float = 10.0) -> tuple[float, float]:
    a = np.radians(deg)
    return rng * np.cos(a), rng * np.sin(a)


def test_turns_to_the_crater_beside_the_route():
    cmap = _catalog([_at_bearing(31.0)])
    assert MastPointer().choose(cmap, POSE) == 30.0
    score = MastPointer().scores(cmap, POSE)
    pans = list(PointingConfig().pans_deg)
    assert score[pans.index(30.0)] > 0.95 and score[pans.index(0.0)] < 0.01 and score[pans.index(-30.0)] < 1e-9


def test_looks_ahead_when_nothing_is_in_reach_or_the_views_tie():
    # too close, beyond twice the full reach for its size (10 m near-rim range for 5 m), too small: none counts
    out_of_reach = _catalog([_at_bearing(0.0, 2.0), _at_bearing(15.0, 23.0), _at_bearing(-30.0, 9.0),
                             _at_bearing(40.0, 16.0)], diameter=5.0)
    craters = reachable(out_of_reach, POSE, PointingConfig())
    assert list(craters.idx) == [2, 3]
    assert craters.p_detect == pytest.approx([1.0, 2.0 - 13.5 / 10.0])    # full reach, then fading to 0 at 20 m
    assert MastPointer().choose(_catalog([_at_bearing(30.0)], diameter=2.0), POSE) == 0.0
    assert MastPointer().choose(CraterMap([], [], []), POSE) == 0.0
    assert MastPointer().choose(_catalog([_at_bearing(0.0), _at_bearing(45.0)]), POSE) == 0.0


def test_prefers_more_craters_and_pose_uncertainty_blurs_the_view():
    two_right = _catalog([_at_bearing(-42.0, 9.0), _at_bearing(-48.0, 11.0), _at_bearing(30.0, 9.0)])
    assert MastPointer().choose(two_right, POSE) == -45.0
    cmap = _catalog([_at_bearing(31.0)])
    sharp = MastPointer().scores(cmap, POSE)
    blurred = MastPointer().scores(cmap, POSE, position_sigma_m=3.0, heading_sigma_rad=np.radians(5.0))
    assert blurred.max() < sharp.max() and np.count_nonzero(blurred > 0.05) > np.count_nonzero(sharp > 0.05)


def test_in_view_probability_is_one_on_axis_and_half_at_the_widened_edge():
    craters = reachable(_catalog([_at_bearing(0.0)]), POSE, PointingConfig())
    half, floor = np.radians(9.85), np.radians(3.0)
    assert in_view_probability(craters, 0.0, half, 0.0, 0.0, floor)[0] > 0.99
    edge = half + 0.5 * craters.angular_radius[0]
    assert in_view_probability(craters, edge, half, 0.0, 0.0, floor)[0] == pytest.approx(0.5, abs=1e-3)


def test_moves_on_to_a_crater_not_seen_in_the_last_frame():
    cmap = _catalog([_at_bearing(30.0, 9.0), _at_bearing(-30.0, 11.0)], diameter=8.0)
    pointer = MastPointer()
    first = pointer.choose(cmap, POSE)
    assert first in (30.0, -30.0)
    assert pointer.choose(cmap, POSE) == -first          # then the other one
    assert pointer.choose(cmap, POSE) == first
    stays = MastPointer(PointingConfig(revisit_weight=1.0))
    assert stays.choose(cmap, POSE) == stays.choose(cmap, POSE)


def test_config_is_validated():
    with pytest.raises(ValueError, match="pans_deg"):
        PointingConfig(pans_deg=())
    with pytest.raises(ValueError, match="half_fov_deg"):
        PointingConfig(half_fov_deg=95.0)
    with pytest.raises(ValueError, match="revisit_weight"):
        PointingConfig(revisit_weight=2.0)
    with pytest.raises(ValueError, match="min_bearing_sigma_deg"):
        PointingConfig(min_bearing_sigma_deg=0.0)
