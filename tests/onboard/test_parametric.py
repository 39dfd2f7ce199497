"""Parametric matcher specifics: analytic derivatives and the Laplace covariance."""
import numpy as np
import pytest
from scipy.optimize import approx_fprime, check_grad

from onboard import CraterMap, ParametricLocalizer, Pose
from onboard.parametric import _MixtureCost


def test_gradient_and_hessian_match_finite_differences():
    rng = np.random.default_rng(0)
    cost = _MixtureCost(rng.normal(0, 20, (6, 2)), rng.normal(0, 20, (6, 9, 2)), rng.normal(0, 1, (6, 9)),
                        rng.uniform(5, 20, (6, 9)), 1e-5, np.array([0.5, 0.2, 0.1]), np.diag([1.0, 2.0, 3.0]), 0.7)
    th = np.array([1.0, -0.5, 0.3])
    assert check_grad(lambda t: cost.fun(t)[0], lambda t: cost.fun(t)[1], th) < 1e-4
    num = np.array([approx_fprime(th, lambda t: cost.fun(t)[1][i], 1e-6) for i in range(3)])
    assert np.allclose(num, cost.hessian(th), atol=1e-3 * np.abs(num).max())


def test_derivatives_hold_with_a_likelihood_exponent_per_detection():
    rng = np.random.default_rng(1)
    alpha = rng.uniform(0.1, 1.0, 6)
    args = (rng.normal(0, 20, (6, 2)), rng.normal(0, 20, (6, 9, 2)), rng.normal(0, 1, (6, 9)),
            rng.uniform(5, 20, (6, 9)), 1e-5, np.array([0.5, 0.2, 0.1]), np.diag([1.0, 2.0, 3.0]))
    cost = _MixtureCost(*args, alpha)
    th = np.array([1.0, -0.5, 0.3])
    assert check_grad(lambda t: cost.fun(t)[0], lambda t: cost.fun(t)[1], th) < 1e-4
    num = np.array([approx_fprime(th, lambda t: cost.fun(t)[1][i], 1e-6) for i in range(3)])
    assert np.allclose(num, cost.hessian(th), atol=1e-3 * np.abs(num).max())
    # equal exponents are the scalar exponent
    same, scalar = _MixtureCost(*args, np.full(6, 0.7)), _MixtureCost(*args, 0.7)
    assert same.fun(th)[0] == pytest.approx(scalar.fun(th)[0])
    np.testing.assert_allclose(same.hessian(th), scalar.hessian(th))


def test_update_pulls_towards_the_craters_and_shrinks_covariance():
    rng = np.random.default_rng(2)
    cmap = CraterMap(rng.uniform(-50, 50, 30), rng.uniform(-50, 50, 30), rng.uniform(4, 15, 30))
    truth = Pose(0.0, 0.0, 0.0)
    near = np.hypot(cmap.x, cmap.y) < 40
    det = np.column_stack([cmap.x[near], cmap.y[near], cmap.diameter[near], np.full(near.sum(), 0.5)])
    gm = ParametricLocalizer(cmap, Pose(1.5, -1.0, 0.02), (2.0, 2.0, 0.05))
    gm.update(det)
    e = gm.estimate()
    assert np.hypot(e.pose.x - truth.x, e.pose.y - truth.y) < 0.3
    assert abs(e.pose.heading) < np.deg2rad(0.5)
    assert np.all(np.linalg.eigvalsh(e.cov) > 0) and np.trace(e.cov[:2, :2]) < 1.0
    assert e.n_matched == near.sum()


def test_wide_prior_uses_the_global_search():
    cmap = CraterMap([0.0, 10.0], [0.0, 5.0], [5.0, 8.0])
    assert ParametricLocalizer(cmap, Pose(0, 0, 0), (50.0, 50.0, 0.1)).searching
    assert not ParametricLocalizer(cmap, Pose(0, 0, 0), (5.0, 5.0, 0.1)).searching
    with pytest.raises(ValueError, match="odometry_noise"):
        ParametricLocalizer(cmap, Pose(0, 0, 0), (5.0, 5.0, 0.1), odometry_noise=np.nan)


@pytest.mark.parametrize("coarse_to_fine", [True, False])
def test_coarse_to_fine_captures_narrow_craters_from_a_distant_prior(coarse_to_fine):
    """Narrow crater Gaussians (0.15 R, exact detections) and a prior 4 m off: only the widened first fit
    reaches the right basin."""
    from onboard.parametric import ParametricConfig
    rng = np.random.default_rng(4)
    cmap = CraterMap(rng.uniform(-40, 40, 40), rng.uniform(-40, 40, 40), rng.uniform(3, 8, 40),
                     sigma=np.full(40, 0.05))
    near = np.hypot(cmap.x, cmap.y) < 25
    det = np.column_stack([cmap.x[near], cmap.y[near], cmap.diameter[near], np.full(near.sum(), 0.1)])
    cfg = ParametricConfig(shape_scale=0.15, coarse_to_fine=coarse_to_fine)
    gm = ParametricLocalizer(cmap, Pose(3.0, -2.5, 0.0), (4.0, 4.0, 0.02), config=cfg)
    gm.update(det)
    err = float(np.hypot(gm.estimate().pose.x, gm.estimate().pose.y))
    assert (err < 0.2) == coarse_to_fine


def test_competing_optima_collapse_to_one_gaussian_covering_both():
    from onboard.parametric import _collapse
    c = np.diag([0.1, 0.1, 1e-4])
    a, b = np.array([0.0, 0.0, 0.0]), np.array([2.0, 0.0, 0.0])
    mean, cov = _collapse([(a, c, 5.0), (b, c, 5.0)])           # equal mass: midway, spread added
    assert np.allclose(mean, [1.0, 0.0, 0.0]) and cov[0, 0] == pytest.approx(0.1 + 1.0)
    mean, cov = _collapse([(a, c, 5.0), (b, c, 25.0)])          # e^-20 less mass: the first mode alone
    assert np.allclose(mean, a, atol=1e-6) and np.allclose(cov, c, atol=1e-6)
    mean, cov = _collapse([(np.array([0.0, 0.0, np.pi - 0.01]), c, 1.0), (np.array([0.0, 0.0, -np.pi + 0.01]), c, 1.0)])
    assert abs(abs(mean[2]) - np.pi) < 1e-6                      # headings averaged across the wrap


def _crowded_case(seed: int):
    rng = np.random.default_rng(seed)
    cmap = CraterMap(rng.uniform(-80, 80, 300), rng.uniform(-80, 80, 300), rng.uniform(3, 20, 300))
    near = np.flatnonzero(np.hypot(cmap.x, cmap.y) < 40)[:20]
    det = np.column_stack([cmap.x[near] + rng.normal(0, 1, len(near)), cmap.y[near] + rng.normal(0, 1, len(near)),
                           cmap.diameter[near], np.full(len(near), 1.0)])
    return cmap, det


def test_candidate_gating_keeps_the_cost_inside_the_gate():
    from onboard.parametric import ParametricConfig
    cmap, det = _crowded_case(3)
    prior, sig = Pose(0.8, -0.6, 0.01), (1.0, 1.0, np.deg2rad(1.0))
    gated = ParametricLocalizer(cmap, prior, sig)._cost(det)
    dense = ParametricLocalizer(cmap, prior, sig, config=ParametricConfig(gate_nats=1e6))._cost(det)
    assert gated.cx.shape[1] < dense.cx.shape[1]          # pruning happened
    rng = np.random.default_rng(4)
    for th in prior.as_array() + rng.normal(0, 1, (20, 3)) * [2.0, 2.0, np.deg2rad(2.0)]:
        f_g, g_g = gated.fun(th)
        f_d, g_d = dense.fun(th)
        assert abs(f_g - f_d) < 1e-2 and np.allclose(g_g, g_d, atol=1e-2 * (1 + np.abs(g_d).max()))


@pytest.mark.parametrize("seed", [5, 6, 7])
def test_solve_lands_on_a_local_minimum_downhill_of_the_start(seed):
    cmap, det = _crowded_case(seed)
    gm = ParametricLocalizer(cmap, Pose(1.5, -1.0, 0.03), (2.0, 2.0, 0.05))
    cost = gm._cost(det)
    start = gm.mean.copy()
    x = gm._solve(cost, start)
    f, g = cost.fun(x)
    assert f <= cost.fun(start)[0]
    assert np.abs(g).max() < 1e-4 and np.linalg.eigvalsh(cost.hessian(x))[0] > 0


def test_positive_definite_check_agrees_with_eigenvalues():
    from onboard.parametric import _positive_definite_3x3
    rng = np.random.default_rng(11)
    for _ in range(500):
        a = rng.normal(size=(3, 3))
        h = a @ a.T - rng.uniform(0, 2) * np.eye(3)
        assert _positive_definite_3x3(h) == (np.linalg.eigvalsh(h)[0] > 0)


def _position_mahalanobis(est, x: float, y: float) -> float:
    d = np.array([est.pose.x - x, est.pose.y - y])
    return float(np.sqrt(d @ np.linalg.solve(est.cov[:2, :2], d)))


@pytest.mark.parametrize("pair_starts", [0, 8])
def test_pair_starts_reach_a_pose_beyond_the_prior_sigma(pair_starts):
    """Truth at the origin sees 3 catalog craters; the prior is 5 m (2.5 sigma) east, where a 4th catalog crater
    explains one detection. Without pair starts the fit stays there, confidently wrong; with them the posterior
    covers the truth."""
    from onboard.parametric import ParametricConfig
    cx, cy, d = np.array([12.0, -6.0, 3.0]), np.array([2.0, 9.0, -10.0]), np.array([5.0, 6.0, 4.5])
    cmap = CraterMap(np.r_[cx, cx[0] + 5.0], np.r_[cy, cy[0]], np.r_[d, d[0]], sigma=np.full(4, 0.2))
    det = np.column_stack([cx, cy, d, np.full(3, 0.3)])
    gm = ParametricLocalizer(cmap, Pose(5.0, 0.0, 0.0), (2.0, 2.0, np.deg2rad(1.0)),
                             config=ParametricConfig(shape_scale=0.15, pair_starts=pair_starts))
    gm.update(det)
    m = _position_mahalanobis(gm.estimate(), 0.0, 0.0)
    assert (m < 2.0) if pair_starts else (m > 3.0)


def test_clutter_hypothesis_keeps_prior_mass_for_a_single_match():
    """One detection 1.5 m from its predicted crater under a 2 m prior: the all-clutter hypothesis keeps part of
    the posterior on the prior (smaller shift, wider covariance); with many matched detections it is irrelevant."""
    from onboard.parametric import ParametricConfig
    cmap = CraterMap([11.5, -30.0], [0.0, 20.0], [5.0, 6.0], sigma=[0.2, 0.2])
    det = np.array([[10.0, 0.0, 5.0, 0.4]])
    out = {}
    for flag in (False, True):
        gm = ParametricLocalizer(cmap, Pose(0.0, 0.0, 0.0), (2.0, 2.0, np.deg2rad(2.0)),
                                 config=ParametricConfig(shape_scale=0.15, clutter_hypothesis=flag))
        gm.update(det)
        out[flag] = gm.estimate()
    assert 0.0 < out[True].pose.x < out[False].pose.x
    assert out[False].cov[0, 0] < out[True].cov[0, 0] < 4.0
    cmap, det = _crowded_case(3)
    for flag in (False, True):
        gm = ParametricLocalizer(cmap, Pose(0.3, -0.2, 0.0), (1.0, 1.0, np.deg2rad(1.0)),
                                 config=ParametricConfig(clutter_hypothesis=flag))
        gm.update(det)
        out[flag] = gm.estimate()
    assert np.allclose(out[True].pose.as_array(), out[False].pose.as_array(), atol=1e-9)
    assert np.allclose(out[True].cov, out[False].cov, atol=1e-12)


def test_median_mixture_variance_ignores_padding():
    """The coarse-to-fine trigger compares against the median variance of real pairs, not of padded slots."""
    log_w = np.array([[0.0, -np.inf, -np.inf], [0.0, 0.0, -np.inf]])
    s2 = np.array([[9.0, 1.0, 1.0], [16.0, 25.0, 1.0]])
    cost = _MixtureCost(np.zeros((2, 2)), np.zeros((2, 3, 2)), log_w, s2, 1e-5, np.zeros(3), np.eye(3))
    assert cost.median_s2 == 16.0
