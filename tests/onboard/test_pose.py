"""Planar geometry: frames, angle wrapping, odometry composition."""
import numpy as np
import pytest

from onboard import Pose
from onboard.geometry import compose, map_to_rover, rover_to_map, wrap_angle


def test_wrap_angle_range_and_scalar_type():
    a = np.array([-7.0, -np.pi, 0.0, np.pi, 3 * np.pi + 0.1])
    w = wrap_angle(a)
    assert np.all((w >= -np.pi) & (w < np.pi))
    assert np.allclose(np.cos(w), np.cos(a)) and np.allclose(np.sin(w), np.sin(a))
    assert isinstance(wrap_angle(4.0), float)
    assert wrap_angle(4.0) == pytest.approx(4.0 - 2 * np.pi)


def test_rover_frame_axes():
    pose = Pose(10.0, 5.0, np.pi / 2)  # facing north
    ahead_left = rover_to_map(pose, [[2.0, 1.0]])[0]  # 2 m forward (north), 1 m left (west)
    assert ahead_left == pytest.approx([9.0, 7.0])


def test_round_trip():
    rng = np.random.default_rng(0)
    pose = Pose(3.0, -4.0, 0.7)
    xy = rng.normal(0, 30, (50, 2))
    assert np.allclose(map_to_rover(pose, rover_to_map(pose, xy)), xy)


def test_compose_drives_in_rover_frame_then_turns():
    p = compose(Pose(0.0, 0.0, np.pi / 2), 1.0, 0.0, 0.5)
    assert (p.x, p.y, p.heading) == pytest.approx((0.0, 1.0, np.pi / 2 + 0.5))
    assert Pose.from_array(Pose(1, 2, 3).as_array()) == Pose(1.0, 2.0, 3.0)
