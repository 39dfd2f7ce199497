"""Global-DEM detector (km-scale grids such as LOLA LDEM): hypotheses, polar images, scorer, detection."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from catalog.detect.classical_dem import fresh_depth_ratio
from catalog.detect.global_dem import (
    DEFAULT_SCORER_WEIGHTS,
    GlobalDemConfig,
    PolarConfig,
    candidate_circles,
    detect_global_dem_craters,
    polar_profiles,
    select_craters,
)
from catalog.detect.global_dem_model import (
    RimScorer,
    ScorerConfig,
    ScorerEnsemble,
    load_scorer,
    save_scorer,
)
from catalog.detect.global_dem_train import (
    JitterConfig,
    TrainConfig,
    _matches_any,
    average_precision,
    jittered_circles,
    member_lons,
)
from catalog.detect.matching import MatchConfig
from catalog.detect.scale_space import ScaleSpaceConfig, depression_candidates, pyramid

RES_M = 7580.0  # LDEM_4 pixel height


def crater_field(shape: tuple[int, int], craters: list[tuple[float, float, float]], res_m: float = RES_M,
                 seed: int = 0, noise: float = 0.02, tilt: float = 0.0) -> np.ndarray:
    """Height (pixel units) with fresh-shaped craters (col, row, D px): parabolic bowl of Pike depth,
    rim 0.3 x depth, ejecta falling as r^-3; plus white noise (pixel units) and a plane tilt (per column)."""
    rows, cols = np.mgrid[0:shape[0], 0:shape[1]].astype(float)
    height = tilt * cols + np.random.default_rng(seed).normal(0.0, noise, shape)
    for c, r, d in craters:
        depth = float(fresh_depth_ratio(d * res_m)) * d
        rim = 0.3 * depth
        rho = np.hypot(cols - c, rows - r) / (d / 2.0)
        height += np.where(rho < 1.0, (depth + rim) * rho ** 2 - depth, rim * np.maximum(rho, 1.0) ** -3)
    return height.astype(np.float32)


CRATERS = [(40.0, 40.0, 12.0), (100.0, 50.0, 24.0), (70.0, 110.0, 40.0), (88.0, 124.0, 18.0)]


def _matched(circles: np.ndarray, truth: tuple[float, float, float], tol: float = 0.25) -> bool:
    off = np.hypot(circles[:, 0] - truth[0], circles[:, 1] - truth[1])
    return bool(np.any((off <= tol * truth[2]) & (np.abs(circles[:, 2] - truth[2]) <= tol * truth[2])))


def test_spatial_maxima_give_more_hypotheses_than_scale_extrema():
    height = crater_field((160, 160), CRATERS)
    strict = depression_candidates(height, ScaleSpaceConfig())
    dense = depression_candidates(height, ScaleSpaceConfig(scale_extrema_only=False))
    assert len(dense) > len(strict)
    assert all(_matched(dense[:, :3], c) for c in CRATERS)


def test_candidates_cover_overlapping_craters():
    height = crater_field((160, 160), CRATERS)
    levels = pyramid(height, 12)
    circles = candidate_circles(levels, np.ones(height.shape, bool), GlobalDemConfig(), None, RES_M)
    assert circles.shape[1] == 3 and np.all(circles[:, 2] >= GlobalDemConfig().scale_space.d_min_px)
    for crater in CRATERS:
        assert _matched(circles, crater), crater


def test_polar_profile_of_a_bowl_is_plane_free_and_round():
    tilted = crater_field((120, 120), [(60.0, 60.0, 30.0)], noise=0.0, tilt=0.3)
    polar = polar_profiles(pyramid(tilted, 12), np.array([[60.0, 60.0, 30.0]]), RES_M)
    config = PolarConfig()
    assert polar.shape == (1, config.n_rays, config.n_samples)
    radial = polar[0].mean(axis=0)
    # floor about one fresh depth below the surroundings, outer half at zero, every ray alike
    assert -1.3 < radial[0] < -0.8
    assert abs(np.median(polar[0][:, config.n_samples // 2:])) < 0.05
    assert polar[0].std(axis=0).max() < 0.1


def test_anisotropic_pixels_make_rays_circular_on_the_ground():
    # a crater on a grid whose pixels are half as wide as tall: D = 30 px along a column, 60 along a row
    rows, cols = np.mgrid[0:120, 0:200].astype(float)
    rho = np.hypot((cols - 100.0) / 2.0, rows - 60.0) / 15.0
    height = np.where(rho < 1.0, rho ** 2 - 1.0, 0.0).astype(np.float32)
    polar = polar_profiles(pyramid(height, 12), np.array([[100.0, 60.0, 30.0]]), RES_M,
                           x_scale=np.full(120, 0.5))
    assert polar[0].std(axis=0).max() < 0.05


@pytest.mark.parametrize("relief_channel", [False, True])
def test_scorer_is_invariant_to_ray_rotation_and_mirror(relief_channel):
    torch.manual_seed(0)
    model = RimScorer(ScorerConfig(relief_channel=relief_channel))
    polar = np.random.default_rng(1).normal(size=(5, 32, 24)).astype(np.float32)
    d = np.array([8.0, 10.0, 20.0, 40.0, 80.0])
    base = model.score(polar, d)
    np.testing.assert_allclose(model.score(np.roll(polar, 7, axis=1), d), base, atol=1e-5)
    np.testing.assert_allclose(model.score(polar[:, ::-1], d), base, atol=1e-5)
    assert np.all((base > 0) & (base < 1))


def test_scorer_round_trip(tmp_path):
    torch.manual_seed(0)
    model = RimScorer(ScorerConfig(channels=4, hidden=8, relief_channel=True))
    path = tmp_path / "scorer.pt"
    save_scorer(model, path, {"note": "test"})
    loaded = load_scorer(path)
    polar = np.random.default_rng(2).normal(size=(3, 32, 24)).astype(np.float32)
    np.testing.assert_allclose(loaded.score(polar, np.full(3, 12.0)), model.score(polar, np.full(3, 12.0)))
    again = tmp_path / "again.pt"
    save_scorer(model, again, {"note": "test"})
    assert again.read_bytes() == path.read_bytes()  # the same model saves to the same bytes
    with pytest.raises(FileNotFoundError, match="missing.pt"):
        load_scorer(tmp_path / "missing.pt")


def test_ensemble_averages_its_members_and_round_trips(tmp_path):
    torch.manual_seed(0)
    config = ScorerConfig(channels=4, hidden=8)
    a, b = RimScorer(config), RimScorer(config)
    polar = np.random.default_rng(4).normal(size=(6, 32, 24)).astype(np.float32)
    d = np.full(6, 10.0)
    ensemble = ScorerEnsemble([a, b])
    np.testing.assert_allclose(ensemble.score(polar, d), 0.5 * (a.score(polar, d) + b.score(polar, d)), rtol=1e-6)
    save_scorer(ensemble, tmp_path / "ensemble.pt", {})
    loaded = load_scorer(tmp_path / "ensemble.pt")
    assert isinstance(loaded, ScorerEnsemble) and len(loaded.members) == 2
    np.testing.assert_allclose(loaded.score(polar, d), ensemble.score(polar, d), rtol=1e-6)
    with pytest.raises(ValueError, match="members"):
        ScorerEnsemble([a, RimScorer(ScorerConfig())])


def test_twofold_scores_use_the_members_that_did_not_train_there(tmp_path):
    from catalog.detect.global_dem_eval import twofold_scores
    torch.manual_seed(0)
    config = ScorerConfig(channels=4, hidden=8)
    a, b = RimScorer(config), RimScorer(config)
    save_scorer(ScorerEnsemble([a, b]), tmp_path / "e.pt", {"members": [{"train_lon": [0.0, 45.0]},
                                                                        {"train_lon": [45.0, 90.0]}]})
    polar = np.random.default_rng(6).normal(size=(3, 32, 24)).astype(np.float32)
    d = np.full(3, 10.0)
    score = twofold_scores(tmp_path / "e.pt", polar, d, np.array([10.0, 60.0, 120.0]))
    np.testing.assert_allclose(score, [b.score(polar[:1], d[:1])[0], a.score(polar[1:2], d[1:2])[0], 0.0], rtol=1e-6)
    save_scorer(a, tmp_path / "single.pt", {})
    with pytest.raises(ValueError, match="ensemble"):
        twofold_scores(tmp_path / "single.pt", polar, d, np.zeros(3))


def test_single_model_files_of_the_first_format_still_load(tmp_path):
    from dataclasses import asdict
    torch.manual_seed(0)
    model = RimScorer(ScorerConfig(channels=4, hidden=8))
    torch.save({"state_dict": model.state_dict(), "config": asdict(model.config), "info": {}}, tmp_path / "old.pt")
    loaded = load_scorer(tmp_path / "old.pt")
    assert isinstance(loaded, RimScorer)
    polar = np.random.default_rng(5).normal(size=(2, 32, 24)).astype(np.float32)
    np.testing.assert_allclose(loaded.score(polar, np.full(2, 9.0)), model.score(polar, np.full(2, 9.0)))


def test_jittered_circles_stay_within_offset_and_scale_on_the_ground():
    px_per_deg = 4.0
    truth = np.array([[100.0, 360.0 - 0.5, 20.0],   # equator
                      [300.0, 120.0 - 0.5, 12.0],   # 60 N: pixels half as wide on the ground
                      [500.0, 360.0 - 0.5, 4.0],    # too small: skipped
                      [600.0, 20.0, 30.0]])         # beyond 62 deg: skipped
    x_scale = np.cos(np.radians(90.0 - (np.arange(720) + 0.5) / px_per_deg))
    config = JitterConfig(per_crater=200)
    out = jittered_circles(truth, config, x_scale, px_per_deg)
    assert out.shape == (400, 3)
    for k, (c, r, d) in enumerate(truth[:2]):
        part = out[200 * k:200 * (k + 1)]
        ground = np.hypot((part[:, 0] - c) * np.interp(part[:, 1], np.arange(720), x_scale), part[:, 1] - r)
        assert ground.max() <= config.max_offset * d + 1e-9 and ground.max() > 0.8 * config.max_offset * d
        assert np.all((part[:, 2] >= 0.65 * d - 1e-9) & (part[:, 2] <= 1.5 * d + 1e-9))
    np.testing.assert_array_equal(jittered_circles(truth, config, x_scale, px_per_deg), out)  # seeded


def test_ensemble_members_split_the_training_longitudes():
    assert member_lons(TrainConfig()) == [(0.0, 90.0)]
    assert member_lons(TrainConfig(members=2)) == [(0.0, 45.0), (45.0, 90.0)]
    assert member_lons(TrainConfig(train_lon=(0.0, 60.0), members=3)) == [(0.0, 20.0), (20.0, 40.0), (40.0, 60.0)]


def test_relief_channel_sees_shallow_craters_at_full_contrast():
    torch.manual_seed(0)
    config = ScorerConfig(relief_channel=True)
    model = RimScorer(config)
    with torch.no_grad():  # silence every input that carries the absolute height scale
        model.ray[0].weight[:, 0] = 0.0
        model.head[0].weight[:, -(config.n_samples + 2):] = 0.0  # ray-mean profile, log D, log relief
    polar = np.random.default_rng(3).uniform(-1.0, 1.0, size=(4, 32, 24)).astype(np.float32)
    d = np.full(4, 12.0)
    np.testing.assert_allclose(model.score(0.2 * polar, d), model.score(polar, d), atol=1e-5)
    # the plain network does see the scale
    plain = RimScorer(ScorerConfig())
    assert np.abs(plain.score(0.2 * polar, d) - plain.score(polar, d)).max() > 1e-4


def test_scoring_restores_the_torch_thread_count():
    before = torch.get_num_threads()
    RimScorer(ScorerConfig()).score(np.zeros((2, 32, 24), np.float32), np.full(2, 10.0), threads=1)
    assert torch.get_num_threads() == before


def test_matches_any_allows_several_hypotheses_per_crater():
    truth = np.array([[0.0, 0.0, 0.0, 20.0], [100.0, 0.0, 0.0, 10.0]])
    det = np.array([[1.0, 0.0, 0.0, 22.0], [0.0, 4.0, 0.0, 18.0], [0.0, 0.0, 0.0, 30.0], [100.0, 3.5, 0.0, 10.0]])
    np.testing.assert_array_equal(_matches_any(det, truth, MatchConfig()), [True, True, False, False])


def test_average_precision_ranks():
    assert average_precision(np.array([0.9, 0.8, 0.1]), np.array([True, True, False])) == pytest.approx(1.0)
    assert average_precision(np.array([0.9, 0.8, 0.1]), np.array([False, True, True])) == pytest.approx(
        (1 / 2 + 2 / 3) / 2)


def test_default_polar_images_fit_the_default_scorer():
    polar, scorer = GlobalDemConfig().polar, ScorerConfig()
    assert (polar.n_rays, polar.n_samples) == (scorer.n_rays, scorer.n_samples)
    np.testing.assert_allclose(PolarConfig(n_samples=4, r_outer=2.0).radii(), [0.25, 0.75, 1.25, 1.75])


@pytest.mark.parametrize("polar", [PolarConfig(n_samples=24, r_outer=2.0), PolarConfig()])
def test_reported_depth_is_rim_to_floor_whatever_the_polar_reach(polar):
    crater = (60.0, 60.0, 20.0)
    height = crater_field((120, 120), [crater], noise=0.0)
    circles = np.array([crater])
    profiles = polar_profiles(pyramid(height, 12), circles, RES_M, config=polar)
    found = select_craters(circles, profiles, np.ones(1), RES_M, GlobalDemConfig(polar=polar))
    true_depth = 1.3 * float(fresh_depth_ratio(crater[2] * RES_M)) * crater[2]  # floor to rim crest
    assert len(found) == 1
    assert found["depth_px"].iloc[0] == pytest.approx(true_depth, rel=0.2)


def test_detect_requires_resolution():
    with pytest.raises(ValueError, match="resolution_m"):
        detect_global_dem_craters(np.zeros((64, 64), np.float32), resolution_m=None)


@pytest.mark.skipif(not DEFAULT_SCORER_WEIGHTS.is_file(), reason="global-DEM scorer weights not built")
def test_shipped_scorer_finds_fresh_craters_and_not_noise():
    height = crater_field((160, 160), CRATERS, seed=3)
    found = detect_global_dem_craters(height, resolution_m=RES_M)
    circles = found[["image_col_px", "image_row_px", "image_diameter_px"]].to_numpy(float)
    assert sum(_matched(circles, c) for c in CRATERS) >= 3
    flat = detect_global_dem_craters(crater_field((160, 160), [], seed=4), resolution_m=RES_M)
    assert len(flat) == 0
    assert set(found.columns) >= {"image_col_px", "depth_px", "sigma_xy_px", "confidence"}


@pytest.mark.slow
@pytest.mark.skipif(not DEFAULT_SCORER_WEIGHTS.is_file(), reason="global-DEM scorer weights not built")
def test_lola_tuning_half_scores(shared_data):
    """LDEM_4 0-90 E (the scorer's training half, so optimistic) vs Head 2010: measured P 0.92 / R 0.77 (cut 0.55)."""
    from catalog.detect.global_dem_eval import detect_lola, score_lola
    found = detect_lola(shared_data / "lola")
    scores = score_lola(found, shared_data / "lola", (0.0, 90.0))
    assert scores["n_truth"] == 158
    assert scores["recall"] >= 0.70 and scores["precision"] >= 0.85


def test_candidates_stay_clear_of_invalid_rows():
    height = crater_field((160, 160), CRATERS)
    valid = np.ones(height.shape, bool)
    valid[:30] = False  # e.g. blanked polar rows
    circles = candidate_circles(pyramid(height, 12), valid, GlobalDemConfig(), None, RES_M)
    assert len(circles) and np.all(circles[:, 1] - circles[:, 2] / 2.0 >= 29.0)
    assert _matched(circles, CRATERS[2])
