"""Terrain: truth table consistent with the DEM, density, determinism, parameter checks."""
from __future__ import annotations

import numpy as np
import pytest

from sim.sfd import SizeFrequency, cumulative_density, read_scc
from sim.terrain import TerrainConfig, add_crater, make_terrain


def _profile_measure(terrain, x, y, diameter):
    """(rim-to-floor depth, crest-to-crest diameter) measured on E-W and N-S profiles through (x, y)."""
    offsets = np.arange(-1.5 * diameter, 1.5 * diameter, terrain.res_m / 2)
    depths, diams = [], []
    for ex, ey in ((1, 0), (0, 1)):
        z = terrain.height_at(x + ex * offsets, y + ey * offsets)
        inner = np.abs(offsets) <= 0.75 * diameter
        floor = z[np.abs(offsets) < 0.2 * diameter].min()
        left = np.argmax(np.where((offsets < 0) & inner, z, -np.inf))
        right = np.argmax(np.where((offsets > 0) & inner, z, -np.inf))
        depths.append(0.5 * (z[left] + z[right]) - floor)
        diams.append(offsets[right] - offsets[left])
    return float(np.mean(depths)), float(np.mean(diams))


@pytest.mark.parametrize("diameter, degradation", [(20.0, 0.0), (12.0, 0.5), (60.0, 0.1), (30.0, 1.0)])
def test_isolated_crater_matches_truth(flat_config, diameter, degradation):
    terrain = make_terrain(flat_config(size_m=200.0), seed=0)
    cid = add_crater(terrain, 5.0, -3.0, diameter, degradation)
    truth = terrain.craters.set_index("crater_id").loc[cid]
    depth, diam = _profile_measure(terrain, 5.0, -3.0, diameter)
    assert depth == pytest.approx(truth.depth_m, rel=0.05)
    assert diam == pytest.approx(truth.diameter_m, rel=0.04)
    assert 0.05 - 1e-9 <= truth.depth_m / truth.diameter_m <= 0.2 + 1e-9


def test_generated_fresh_craters_match_truth():
    terrain = make_terrain(TerrainConfig(size_m=300.0, res_m=0.25), seed=11)
    c = terrain.craters
    # young, large, away from the edge: later craters rarely overprint them
    young = c[(c.age < 0.25) & (c.diameter_m > 8.0) & (c.x_m.abs() < 120) & (c.y_m.abs() < 120)]
    assert len(young) >= 5
    ratios = []
    for row in young.itertuples():
        depth, diam = _profile_measure(terrain, row.x_m, row.y_m, row.diameter_m)
        ratios.append((depth / row.depth_m, diam / row.diameter_m))
    ratios = np.array(ratios)
    assert np.median(ratios[:, 0]) == pytest.approx(1.0, abs=0.15)
    assert np.median(ratios[:, 1]) == pytest.approx(1.0, abs=0.08)


def test_crater_density_matches_sfd():
    config = TerrainConfig(size_m=400.0, res_m=0.5)
    terrain = make_terrain(config, seed=5)
    area_km2 = 0.16
    n5 = cumulative_density(terrain.craters.diameter_m.to_numpy(), area_km2, np.array([5.0]))[0]
    expected = float(config.sfd.cumulative(5.0))
    assert n5 > 1000.0                                 # young mare: > 10^3 craters per km^2 with D > 5 m
    assert n5 == pytest.approx(expected, rel=4.0 / np.sqrt(expected * area_km2))


def test_default_sfd_consistent_with_real_counts(shared_data):
    import pandas as pd

    labels = sorted((shared_data / "lro_nac_ce4" / "train").glob("*.txt"))
    assert labels
    diam = np.concatenate([pd.read_csv(f, sep=None, engine="python").iloc[:, 3].to_numpy() * 0.5 for f in labels])
    bins = np.array([5.0, 10.0, 20.0, 50.0])
    observed = cumulative_density(diam, len(labels) * 0.16, bins)        # 800 px x 0.5 m tiles
    np.testing.assert_allclose(SizeFrequency().cumulative(bins), observed, rtol=0.3)
    d6, area6 = read_scc(shared_data / "crater_counts" / "CE-6 8-km vicinity.scc")
    n200 = cumulative_density(d6, area6, np.array([200.0]))[0]
    assert SizeFrequency().cumulative(200.0) == pytest.approx(n200, rel=0.3)


def test_sfd_sampling_follows_the_curve():
    sfd = SizeFrequency()
    d = sfd.sample(50.0, 2.0, 200.0, np.random.default_rng(0))
    for lo in (2.0, 6.0, 20.0, 60.0):
        want = (sfd.cumulative(lo) - sfd.cumulative(200.0)) * 50.0
        assert np.sum(d >= lo) == pytest.approx(want, rel=4.0 / np.sqrt(want) + 0.01)


def test_deterministic_for_a_seed():
    config = TerrainConfig(size_m=100.0, res_m=0.5)
    a, b, c = make_terrain(config, seed=1), make_terrain(config, seed=1), make_terrain(config, seed=2)
    np.testing.assert_array_equal(a.height, b.height)
    assert a.craters.equals(b.craters)
    assert not np.array_equal(a.height, c.height)


def test_grid_geometry_and_height_at(flat_config):
    terrain = make_terrain(flat_config(size_m=100.0, res_m=0.5, slope_deg=5.0, slope_azimuth_deg=90.0), seed=0)
    assert terrain.height.shape == (200, 200) and terrain.height.dtype == np.float32
    assert terrain.x_west_m == -50.0 and terrain.y_north_m == 50.0
    assert terrain.transform.a == 0.5 and terrain.transform.e == -0.5
    # surface rises towards the east by tan(5 deg)
    rise = terrain.height_at(10.0, 0.0) - terrain.height_at(-10.0, 0.0)
    assert rise == pytest.approx(20.0 * np.tan(np.radians(5.0)), rel=1e-3)


def test_fast_path_for_training_tiles():
    import time

    t0 = time.perf_counter()
    make_terrain(TerrainConfig(size_m=200.0, res_m=0.5), seed=0)
    assert time.perf_counter() - t0 < 2.0


@pytest.mark.parametrize("kwargs, word", [
    ({"size_m": -1.0}, "size_m"), ({"res_m": 0.0}, "res_m"), ({"size_m": 5000.0, "res_m": 0.02}, "GB"),
    ({"hurst": 1.5}, "hurst"), ({"slope_deg": 60.0}, "slope_deg"), ({"crater_max_m": 0.1}, "crater_max_m"),
])
def test_bad_parameters_rejected(kwargs, word):
    with pytest.raises(ValueError, match=word):
        TerrainConfig(**kwargs)


def test_truth_table_carries_the_apparent_state():
    terrain = make_terrain(TerrainConfig(size_m=200.0, res_m=0.5), seed=4)
    c = terrain.craters
    assert {"apparent_depth_m", "apparent_diameter_m", "rim_overprint_fraction", "obliterated"} <= set(c)
    assert c.obliterated.dtype == bool and 0.0 < c.obliterated.mean() < 0.5
    assert c.apparent_depth_m.notna().mean() > 0.95 and c.rim_overprint_fraction.between(0.0, 1.0).all()
    young = c[(c.age < 0.25) & (c.diameter_m > 8.0) & ~c.obliterated]
    assert len(young) >= 3
    # young craters look (nearly) as formed: the profile puts the crest where the truth says
    assert np.median(young.apparent_depth_m / young.depth_m) == pytest.approx(1.0, abs=0.1)
    assert np.median(young.apparent_diameter_m / young.diameter_m) == pytest.approx(1.0, abs=0.03)


def test_isolated_crater_apparent_state_matches_its_formed_state(flat_config):
    terrain = make_terrain(flat_config(size_m=100.0, res_m=0.5), seed=0)
    cid = add_crater(terrain, 0.0, 0.0, 15.0, 0.3)
    row = terrain.craters.set_index("crater_id").loc[cid]
    assert row.apparent_depth_m == pytest.approx(row.depth_m, rel=0.02)
    assert row.apparent_diameter_m == pytest.approx(row.diameter_m, rel=0.01)
    assert row.rim_overprint_fraction == 0.0 and not row.obliterated


def test_younger_larger_crater_obliterates_and_smaller_one_does_not(flat_config):
    terrain = make_terrain(flat_config(size_m=100.0, res_m=0.5), seed=0)
    old_small = add_crater(terrain, -20.0, 0.0, 8.0, 0.2)
    old_large = add_crater(terrain, 20.0, 0.0, 30.0, 0.2)
    add_crater(terrain, -19.0, 0.0, 16.0, 0.0)      # covers the whole small crater
    add_crater(terrain, 22.0, 3.0, 6.0, 0.0)        # a small crater on the large crater's floor
    c = terrain.craters.set_index("crater_id")
    assert c.loc[old_small, "obliterated"] and c.loc[old_small, "rim_overprint_fraction"] == 1.0
    assert not c.loc[old_large, "obliterated"] and c.loc[old_large, "rim_overprint_fraction"] == 0.0
    assert c.loc[old_large, "apparent_depth_m"] > 0.5 * c.loc[old_large, "depth_m"]
