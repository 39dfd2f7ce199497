"""Cramer-Rao bounds: closed forms and the recursive posterior bound."""
import numpy as np
import pytest

from onboard import Pose
from onboard.crb import PosteriorCRB, crb, fisher_information
from onboard.motion import MotionNoise


def test_symmetric_constellation_closed_form():
    # n craters on a circle of radius r around the rover: var(x) = var(y) = sigma^2 / n, var(h) = sigma^2 / (n r^2)
    n, r, s = 8, 20.0, 3.0
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    pose = Pose(5.0, -3.0, 0.4)
    xy = np.column_stack([pose.x + r * np.cos(a), pose.y + r * np.sin(a)])
    c = crb(pose, xy, s)
    assert np.allclose(np.diag(c), [s**2 / n, s**2 / n, s**2 / (n * r**2)])
    assert np.allclose(c, c.T)


def test_single_crater_is_unbounded_without_prior():
    pose = Pose(0, 0, 0)
    assert np.all(np.isinf(crb(pose, [[10.0, 0.0]], 1.0)))
    assert np.all(np.isfinite(crb(pose, [[10.0, 0.0]], 1.0, prior_cov=np.eye(3))))


def test_bound_matches_least_squares_monte_carlo():
    rng = np.random.default_rng(3)
    pose = Pose(0.0, 0.0, 0.0)
    xy = rng.uniform(-40, 40, (6, 2))
    s = 2.0
    est = []
    for _ in range(2000):  # linearised least squares (Gauss-Newton step from the truth) = efficient estimator
        z = xy + rng.normal(0, s, xy.shape)  # rover frame = map frame at this pose
        h = np.zeros((12, 3))
        h[0::2, 0] = h[1::2, 1] = 1.0
        h[0::2, 2], h[1::2, 2] = -xy[:, 1], xy[:, 0]
        est.append(np.linalg.lstsq(h, (xy - z).ravel(), rcond=None)[0])
    est = np.array(est)
    bound = crb(pose, xy, s)
    assert np.allclose(np.diag(np.cov(est.T)), np.diag(bound), rtol=0.1)
    nees = np.einsum("ni,ij,nj->n", est, np.linalg.inv(bound), est)
    assert nees.mean() == pytest.approx(3.0, abs=0.2)


def test_posterior_bound_grows_with_odometry_and_shrinks_with_craters():
    b = PosteriorCRB(np.diag([1.0, 1.0, 1e-4]), MotionNoise())
    pose = Pose(0, 0, 0)
    b.predict(pose, 10.0, 0.0, 0.0)
    grown = np.trace(b.cov[:2, :2])
    assert grown > 2.0
    b.update(Pose(10, 0, 0), [[20.0, 5.0], [0.0, -10.0], [15.0, 15.0]], 3.0)
    assert np.trace(b.cov[:2, :2]) < grown
    assert fisher_information(pose, np.zeros((0, 2)), 1.0) == pytest.approx(np.zeros((3, 3)))
