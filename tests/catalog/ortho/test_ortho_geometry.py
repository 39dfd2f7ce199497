"""Geometry helpers of the ortho pipeline on exact synthetic data."""
from __future__ import annotations

import numpy as np
from ortho_scene import nadir_rotation

from catalog.ortho.adjust import Observations
from catalog.ortho.cameras import FramePose, Intrinsics, matrix_from_quat_wxyz, quat_wxyz_from_matrix
from catalog.ortho.features import cap_features
from catalog.ortho.orthorectify import expected_error_m, ground_footprint
from catalog.ortho.georegister import anchor_to_pnp, triangulate_midpoint
from catalog.ortho.surface import Grid

INTR = Intrinsics(500.0, 500.0, 255.5, 255.5, 512, 512)


def _pose(name, yaw, tilt, C):
    return FramePose(name, nadir_rotation(yaw, tilt), np.asarray(C, float))


def test_quaternion_round_trip_and_convention():
    R = nadir_rotation(0.3, (0.02, -0.01))
    q = quat_wxyz_from_matrix(R)
    assert q[0] >= 0 and abs(np.linalg.norm(q) - 1) < 1e-12
    assert np.allclose(matrix_from_quat_wxyz(q), R)
    # nadir camera: optical axis (camera z) points down in the map frame, image x points east
    R0 = nadir_rotation(0.0)
    assert np.allclose(R0[2], [0, 0, -1]) and np.allclose(R0[0], [1, 0, 0])


def test_projection_and_footprint_of_a_nadir_camera():
    pose = _pose("a", 0.0, (0.0, 0.0), [10.0, 20.0, 100.0])
    uv, depth = pose.project(INTR.K, np.array([[10.0, 20.0, 0.0], [10.0 + 100 / 500 * 50, 20.0, 0.0]]))
    assert np.allclose(uv[0], [255.5, 255.5]) and np.allclose(depth, 100.0)
    assert np.allclose(uv[1], [305.5, 255.5])  # 50 px east of the principal point
    poly = ground_footprint(pose, INTR, 0.0)
    half = 100.0 * 255.5 / 500.0
    assert np.allclose(poly.min(axis=0), [10 - half, 20 - half]) and np.allclose(poly.max(axis=0), [10 + half, 20 + half])


def test_midpoint_triangulation_recovers_points_from_exact_views():
    rng = np.random.default_rng(0)
    poses = [_pose(f"f{i}", 0.05 * i, (0.01 * i, -0.01 * i), [i * 2.0, -i * 1.0, 150.0 - 20 * i]) for i in range(4)]
    X = np.column_stack([rng.uniform(-30, 30, 50), rng.uniform(-30, 30, 50), rng.uniform(-3, 3, 50)])
    cam, uv, target = [], [], []
    for i, p in enumerate(poses):
        u, _ = p.project(INTR.K, X)
        cam += [i] * len(X)
        uv.append(u)
        target += list(range(len(X)))
    obs = Observations(np.array(cam), np.vstack(uv), np.array(target))
    assert np.allclose(triangulate_midpoint(poses, obs, INTR.K), X, atol=1e-4)


def test_anchor_moves_unanchored_frames_rigidly_with_their_neighbour():
    truth = {f"f{i}": _pose(f"f{i}", 0.1 * i, (0.0, 0.0), [i, 0.0, 200.0 - 30 * i]) for i in range(3)}
    # the model is the truth tilted by 1 deg about the ground origin: a rigid world rotation
    tilt = nadir_rotation(0.0, (np.radians(1.0), 0.0)) @ nadir_rotation(0.0).T
    model = {n: FramePose(n, p.R @ tilt.T, tilt @ p.C) for n, p in truth.items()}
    anchored = anchor_to_pnp(model, {"f0": truth["f0"]}, sorted(truth))
    for n in truth:
        assert np.allclose(anchored[n].R, truth[n].R, atol=1e-9)
        assert np.allclose(anchored[n].C, truth[n].C, atol=1e-6)


def test_grid_covers_bounds_on_a_res_aligned_lattice():
    g = Grid.covering((-10.03, -5.0, 10.0, 5.01), 0.2)
    assert g.x_west <= -10.03 and g.y_north >= 5.01
    assert np.isclose(g.x_west / 0.2, round(g.x_west / 0.2)) and np.isclose(g.y_north / 0.2, round(g.y_north / 0.2))
    x, y = g.centres()
    assert x.shape == g.shape and x.max() + 0.1 >= 10.0 and y.min() - 0.1 <= -5.0


def test_expected_error_prefers_a_nadir_view_once_the_output_grid_is_resolved():
    # two frames finer than the 0.2 m grid: the more oblique one is worse; a coarse frame is worse still
    err = expected_error_m(np.array([0.08, 0.15, 0.6]), np.array([0.4, 0.1, 0.0]), 0.2, 0.3)
    assert err[1] < err[0] < err[2]
    assert np.isclose(err[1], np.hypot(0.2, 0.03)) and np.isclose(err[2], 0.6)


def test_cap_features_keeps_the_largest_scales_in_order():
    rng = np.random.default_rng(0)
    scale = rng.uniform(1, 10, 50)
    kp, desc = np.arange(50)[:, None] * np.ones((1, 4)), np.arange(50)[:, None] * np.ones((1, 3))
    ck, cd = cap_features(kp, desc, scale, 10)
    assert len(ck) == len(cd) == 10 and np.all(np.diff(ck[:, 0]) > 0)
    assert set(ck[:, 0].astype(int)) == set(np.argsort(-scale)[:10])
    assert cap_features(kp, desc, scale, 60)[0] is kp
