"""Behaviour both estimators promise (particle filter and parametric matcher), on the benchmark's worlds."""
from dataclasses import replace

import numpy as np
import pytest

from onboard import Estimate, ParametricLocalizer, ParticleFilter, Pose
from pipelines.bench.loc_world import WorldConfig, detect, make_traverse, make_world, odometry

FAST = WorldConfig(length_m=60.0)


def make(kind, cmap, prior, sigma, seed=0):
    if kind == "pf":
        return ParticleFilter(cmap, prior, sigma, n_particles=3000, seed=seed)
    return ParametricLocalizer(cmap, prior, sigma)


def drive(kind, cfg, seed, prior_offset=(0.0, 0.0, 0.0), det_sigma=None, columns=4):
    """Run one traverse; returns (estimator, final truth pose, list of estimates).

    ``det_sigma`` overrides the detections' sigma column; ``columns=3`` drops it (estimator defaults apply).
    """
    world = make_world(cfg, seed)
    poses = make_traverse(cfg, seed)
    rng = np.random.default_rng(seed)
    prior = Pose.from_array(poses[0].as_array() + np.asarray(prior_offset))
    est = make(kind, world.catalog, prior, cfg.prior_sigma_rad, seed)
    out = []
    for i, inc in enumerate(odometry(poses, cfg, rng)):
        det, _ = detect(world, poses[i + 1], rng)
        if det_sigma is not None:
            det[:, 3] = det_sigma
        det = det[:, :columns]
        est.predict(*inc)
        est.update(det)
        out.append(est.estimate())
    return est, poses[-1], out


def pose_error(e: Estimate, truth: Pose) -> tuple[float, float]:
    return float(np.hypot(e.pose.x - truth.x, e.pose.y - truth.y)), float(
        np.rad2deg(abs((e.pose.heading - truth.heading + np.pi) % (2 * np.pi) - np.pi)))


@pytest.mark.parametrize("kind", ["pf", "gm"])
def test_noiseless_world_converges_to_truth(kind):
    cfg = replace(FAST, pos_sigma_m=0.02, diam_sigma_m=0.02, translation_rel=1e-4, heading_per_m=1e-6,
                  prior_sigma=(1.0, 1.0, 1.0))
    _, truth, ests = drive(kind, cfg, seed=2, prior_offset=(0.8, -0.6, np.deg2rad(0.8)), det_sigma=1.0)
    err, herr = pose_error(ests[-1], truth)
    assert err < 0.3 and herr < 0.5
    assert ests[-1].status == "tracking" and ests[-1].n_matched > 0


@pytest.mark.parametrize("kind", ["pf", "gm"])
def test_rotated_world_is_recovered(kind):
    cfg = replace(FAST, prior_sigma=(2.0, 2.0, 10.0))
    _, truth, ests = drive(kind, cfg, seed=3, prior_offset=(1.0, 1.0, np.deg2rad(8.0)))
    err, herr = pose_error(ests[-1], truth)
    assert err < 1.5 and herr < 1.5


@pytest.mark.parametrize("kind", ["pf", "gm"])
def test_zero_detections_keep_the_prior(kind):
    world = make_world(FAST, 0)
    prior, sigma = Pose(10.0, -20.0, 0.3), (2.0, 3.0, 0.05)
    est = make(kind, world.catalog, prior, sigma)
    est.update(np.zeros((0, 3)))
    e = est.estimate()
    assert e.pose.x == pytest.approx(prior.x, abs=0.15) and e.pose.y == pytest.approx(prior.y, abs=0.2)
    assert e.pose.heading == pytest.approx(prior.heading, abs=0.005)
    assert np.allclose(np.sqrt(np.diag(e.cov)), sigma, rtol=0.08)


@pytest.mark.parametrize("kind", ["pf", "gm"])
def test_long_blind_drive_stays_finite(kind):
    world = make_world(FAST, 0)
    est = make(kind, world.catalog, Pose(0.0, 0.0, 0.0), (1.0, 1.0, 0.01))
    for _ in range(400):
        est.predict(2.0, 0.0, 0.001)
        est.update(np.zeros((0, 4)))
    e = est.estimate()
    assert np.all(np.isfinite(e.pose.as_array())) and np.all(np.isfinite(e.cov))
    assert np.all(np.linalg.eigvalsh(e.cov) > 0)
    assert np.hypot(e.pose.x, e.pose.y) > 500.0  # it drove on


@pytest.mark.parametrize("kind", ["pf", "gm"])
def test_bad_input_raises(kind):
    world = make_world(FAST, 0)
    est = make(kind, world.catalog, Pose(0.0, 0.0, 0.0), (1.0, 1.0, 0.01))
    with pytest.raises(ValueError, match="detections"):
        est.update(np.array([[1.0, np.nan, 3.0]]))
    with pytest.raises(ValueError, match="detections"):
        est.update(np.ones((4, 2)))
    with pytest.raises(ValueError, match="detections"):
        est.update(np.array([[1.0, 2.0, -3.0]]))
    with pytest.raises(ValueError, match="predict"):
        est.predict(1.0, np.inf, 0.0)
    with pytest.raises(ValueError, match="prior_sigma"):
        make(kind, world.catalog, Pose(0.0, 0.0, 0.0), (1.0, -1.0, 0.01))
    with pytest.raises(ValueError, match="prior"):
        make(kind, world.catalog, Pose(np.nan, 0.0, 0.0), (1.0, 1.0, 0.01))


@pytest.mark.parametrize("kind", ["pf", "gm"])
def test_wide_prior_is_lost_until_the_global_fix(kind):
    cfg = replace(WorldConfig(), length_m=150.0, prior_sigma=(60.0, 60.0, 10.0))
    est, truth, ests = drive(kind, cfg, seed=4, prior_offset=(70.0, -50.0, np.deg2rad(6.0)), columns=3)
    assert ests[0].status == "lost" and not np.isnan(ests[0].cov).any()
    assert ests[-1].status == "tracking" and not est.searching
    err, herr = pose_error(ests[-1], truth)
    assert err < 1.5 and herr < 2.0
