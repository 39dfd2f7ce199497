"""Particle-filter specifics: determinism, resampling, coverage switch, likelihood table."""
import numpy as np
import pytest

from onboard import CraterMap, ParticleFilter, Pose
from onboard.likelihood_field import LikelihoodField, MeasurementConfig
from onboard.particle_filter import PFConfig, sigma_groups


@pytest.fixture
def cmap():
    rng = np.random.default_rng(5)
    return CraterMap(rng.uniform(-200, 200, 100), rng.uniform(-200, 200, 100), rng.uniform(2, 20, 100))


def detections_at(cmap, pose, rng, sigma=1.0):
    c, s = np.cos(pose.heading), np.sin(pose.heading)
    d = np.column_stack([cmap.x - pose.x, cmap.y - pose.y])
    z = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]])
    near = np.hypot(*z.T) < 40
    return np.column_stack([z[near] + rng.normal(0, sigma, (near.sum(), 2)), cmap.diameter[near]])


def test_same_seed_same_result_and_different_seed_differs(cmap):
    rng = np.random.default_rng(0)
    det = detections_at(cmap, Pose(0, 0, 0.2), rng)
    out = []
    for seed in (7, 7, 8):
        pf = ParticleFilter(cmap, Pose(1.0, -1.0, 0.2), (2.0, 2.0, 0.03), n_particles=2000, seed=seed)
        pf.predict(0.5, 0.0, 0.0)
        pf.update(det)
        out.append(pf.estimate().pose.as_array())
    assert np.array_equal(out[0], out[1]) and not np.array_equal(out[0], out[2])


def test_update_resamples_and_keeps_weights_normalised(cmap):
    rng = np.random.default_rng(1)
    truth = Pose(10.0, 5.0, 0.5)
    pf = ParticleFilter(cmap, Pose(12.0, 3.0, 0.5), (3.0, 3.0, 0.05), n_particles=4000, seed=1)
    for _ in range(5):
        det = detections_at(cmap, truth, rng)
        pf.update(det)
        e = pf.estimate()
        assert 1.0 <= e.neff <= 4000 * (1 + 1e-9) and np.isfinite(e.cov).all()
    assert np.hypot(e.pose.x - truth.x, e.pose.y - truth.y) < 1.0
    assert e.position_std_m < 1.5 and e.n_matched == len(det) >= 2


def test_prior_too_wide_for_the_particles_switches_to_global_search(cmap):
    narrow = ParticleFilter(cmap, Pose(0, 0, 0), (5.0, 5.0, 0.05), n_particles=1000)
    wide = ParticleFilter(cmap, Pose(0, 0, 0), (100.0, 100.0, 0.3), n_particles=1000)
    assert not narrow.searching and wide.searching
    e = wide.estimate()
    assert e.status == "lost" and np.allclose(np.sqrt(np.diag(e.cov)), (100.0, 100.0, 0.3))


def test_likelihood_table_peaks_at_catalog_craters(cmap):
    cfg = MeasurementConfig()
    fld = LikelihoodField(cmap, (0.0, 0.0), 60.0, 3.0, cfg)
    i = int(np.argmin(np.hypot(cmap.x, cmap.y)))
    det = np.array([[0.0, 0.0, cmap.diameter[i]]])
    at = fld.log_likelihood(np.array([cmap.x[i]]), np.array([cmap.y[i]]), np.zeros(1), det)[0, 0]
    # 3 sigma away from every crater ~ clutter level; on the crater: the Gaussian peak dominates
    assert at > fld.log_clutter + 3.0
    peak = np.log(cfg.clutter_per_m2 + 1.0 / (2 * np.pi * 9.0))
    assert at == pytest.approx(peak, abs=1.0)
    far = fld.log_likelihood(np.array([cmap.x[i] + 0.5]), np.array([cmap.y[i]]), np.zeros(1),
                             np.array([[0.0, 0.0, 200.0]]))[0, 0]
    assert far < at  # incompatible diameter scores lower at the same place


def test_cloud_grown_too_wide_returns_to_global_search(cmap):
    pf = ParticleFilter(cmap, Pose(0.0, 0.0, 0.0), (1.0, 1.0, 0.01), n_particles=30, seed=2)
    for _ in range(300):  # 600 m blind: the cloud outgrows 30 particles
        pf.predict(2.0, 0.0, 0.0)
    assert not pf.searching and pf.estimate().status == "lost"  # spread > lost_std_m
    pf.update(np.array([[5.0, 0.0, 5.0]]))
    e = pf.estimate()
    assert pf.searching and e.status == "lost" and e.pose.x == pytest.approx(600.0, abs=30.0)


def test_tempering_discounts_repeated_catalog_errors():
    cfg = MeasurementConfig(catalog_error_sightings=10.0)
    assert cfg.tempering(9.0, 0.0) == 1.0  # exact catalog: sightings are independent
    assert cfg.tempering(9.0, 1.0) == pytest.approx(10.0 / 19.0)
    assert cfg.tempering(9.0, 4.0) < cfg.tempering(9.0, 1.0)


def test_sighting_exponents_front_load_the_first_sightings_of_a_crater():
    cfg = MeasurementConfig(catalog_error_sightings=10.0, sighting_max_exponent=0.5)
    var_det, var_cat = 0.09, 0.09                 # equal detection and catalog errors: uniform exponent 2 / 11
    uniform = cfg.tempering(var_det, var_cat)
    assert cfg.sighting_exponents(var_det, var_cat, None) == uniform
    e = cfg.sighting_exponents(var_det, var_cat, np.array([0, 1, 2, 3, 50]))
    assert e[0] == uniform                        # not matched to a catalog crater: unchanged
    assert e[1] == 0.5                            # the exact model's 1 for a first sighting, capped
    assert e[2] == pytest.approx(1.0 / 3.0)       # 2 x (1 / 1.5 - 1 / 2): what a second sighting adds
    assert e[3] == e[4] == uniform                # later ones: floored at the uniform exponent
    # an exact catalog: sightings are independent, every one counts fully whatever the cap
    assert np.all(cfg.sighting_exponents(var_det, 0.0, np.array([0, 1, 7])) == 1.0)
    # the cap at the uniform exponent is the uniform model
    flat = MeasurementConfig(sighting_max_exponent=0.0)
    assert np.all(flat.sighting_exponents(var_det, var_cat, np.array([1, 2, 3])) == flat.tempering(var_det, var_cat))


def test_a_first_sighting_tightens_the_particle_filter_more_than_an_unmatched_detection(cmap):
    rng = np.random.default_rng(4)
    truth = Pose(10.0, 5.0, 0.5)
    det = detections_at(cmap, truth, rng, sigma=0.3)
    det = np.column_stack([det, np.full(len(det), 0.3)])
    cat = CraterMap(cmap.x, cmap.y, cmap.diameter, sigma=np.full(len(cmap), 0.3))
    spread = {}
    for label, sightings in (("unmatched", None), ("first", np.ones(len(det), int))):
        pf = ParticleFilter(cat, Pose(11.0, 4.0, 0.5), (2.0, 2.0, 0.03), n_particles=4000, seed=3)
        pf.update(det, sightings)
        spread[label] = pf.estimate().position_std_m
    assert spread["first"] < 0.8 * spread["unmatched"]
    with pytest.raises(ValueError, match="sightings"):
        pf.update(det, np.ones(len(det) + 1, int))


def test_sigma_groups_split_near_and_far_detections():
    groups = sigma_groups(np.array([0.5, 3.0, 0.6, np.nan, 0.9, 2.5]), ratio=2.0)
    assert [g.tolist() for g in groups] == [[0, 2, 4], [5, 1], [3]]


def test_each_detection_counts_with_its_own_sigma():
    """Precise near detections (0.2 m) beside poor ones (4 m): the posterior is as tight as the precise ones allow,
    not blurred to one shared kernel."""
    rng = np.random.default_rng(6)
    cmap = CraterMap(rng.uniform(-200, 200, 500), rng.uniform(-200, 200, 500), rng.uniform(2, 20, 500))
    truth = Pose(0.0, 0.0, 0.0)
    det = detections_at(cmap, truth, np.random.default_rng(3), sigma=0.0)
    near = np.hypot(det[:, 0], det[:, 1]) < 25
    assert near.sum() >= 2 and (~near).sum() >= 2
    rng = np.random.default_rng(4)
    sig = np.where(near, 0.2, 4.0)
    noisy = np.column_stack([det[:, :2] + rng.standard_normal((len(det), 2)) * sig[:, None], det[:, 2], sig])

    def posterior_std(d):
        pf = ParticleFilter(cmap, Pose(0.5, -0.5, 0.0), (1.5, 1.5, 0.02), n_particles=6000, seed=2)
        pf.update(d)
        return pf.estimate().position_std_m

    mixed = posterior_std(noisy)
    shared = posterior_std(np.column_stack([noisy[:, :3], np.full(len(noisy), np.median(sig))]))
    precise_only = posterior_std(noisy[near])
    assert mixed < 0.6 * shared and mixed <= precise_only * 1.05
    with pytest.raises(ValueError, match="sigma_group_ratio"):
        ParticleFilter(cmap, truth, (1.0, 1.0, 0.01), config=PFConfig(sigma_group_ratio=1.0))


def test_likelihood_gather_matches_a_direct_table_lookup(cmap):
    """The remap-based gather reads, for every (pose, detection), the cell of its diameter bin under the point."""
    fld = LikelihoodField(cmap, (0.0, 0.0), 60.0, 2.0, MeasurementConfig())
    rng = np.random.default_rng(9)
    x, y, h = rng.uniform(-20, 20, 300), rng.uniform(-20, 20, 300), rng.uniform(-np.pi, np.pi, 300)
    det = np.column_stack([rng.uniform(-25, 25, 7), rng.uniform(-25, 25, 7), rng.uniform(2, 30, 7)])
    got = fld.log_likelihood(x, y, h, det)
    px = x[:, None] + np.cos(h)[:, None] * det[:, 0] - np.sin(h)[:, None] * det[:, 1]
    py = y[:, None] + np.sin(h)[:, None] * det[:, 0] + np.cos(h)[:, None] * det[:, 1]
    col0, row0 = fld.bin_origins(det[:, 2])
    want = fld.image[row0 + np.floor((py - fld.y0) / fld.res).astype(int),
                     col0 + np.floor((px - fld.x0) / fld.res).astype(int)]
    assert got.shape == (300, 7) and got.dtype == np.float32
    assert np.mean(got == want) > 0.999   # float32 coordinates may round a point on a cell edge to the neighbour
    assert np.allclose(got, want, atol=1.0)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_systematic_indices_match_a_binary_search_per_position(seed):
    from onboard.particle_filter import systematic_indices
    rng = np.random.default_rng(seed)
    w = rng.exponential(size=500) ** 3          # uneven weights, some particles drawn many times
    w /= w.sum()
    u = rng.random()
    cdf = np.cumsum(w)
    cdf[-1] = 1.0
    want = np.searchsorted(cdf, (u + np.arange(500)) / 500)
    assert np.array_equal(systematic_indices(w, u), want)
