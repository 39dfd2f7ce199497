"""``onboard.Localizer``: one cycle from odometry + lidar scan to pose, tile handling and bad input.

The catalog here is a STAND-IN built from the test world's own truth (written with the ground writer into a
temporary directory); the pipelines localize against the catalog that ``make map`` builds.
"""
from __future__ import annotations

import shutil

import numpy as np
import pandas as pd
import pytest
from test_detect_synthetic import lidar_scan

from catalog.crs import site_crs
from catalog.db import write_catalog
from catalog.db.writer import CatalogConfig
from onboard import Pose
from onboard.geometry import map_to_rover
from onboard.localizer import Localizer, LocalizerConfig

TRUE_POSE = Pose(40.0, -30.0, np.deg2rad(20.0))
SIGMA = (1.0, 1.0, np.deg2rad(1.0))


def _world(seed: int = 0) -> pd.DataFrame:
    """Craters (map frame) around the true pose: a few close enough for the lidar, the rest far away."""
    rng = np.random.default_rng(seed)
    near_rover = [(8.0, 3.0, 7.0), (4.0, -7.0, 5.0), (-9.0, 6.0, 9.0)]
    xy = np.array([c[:2] for c in near_rover])
    c, s = np.cos(TRUE_POSE.heading), np.sin(TRUE_POSE.heading)
    mx = TRUE_POSE.x + c * xy[:, 0] - s * xy[:, 1]
    my = TRUE_POSE.y + s * xy[:, 0] + c * xy[:, 1]
    far = rng.uniform(-450.0, 450.0, (60, 2))
    far = far[np.hypot(far[:, 0] - TRUE_POSE.x, far[:, 1] - TRUE_POSE.y) > 60.0]
    return pd.DataFrame({"x_m": np.concatenate([mx, far[:, 0]]), "y_m": np.concatenate([my, far[:, 1]]),
                         "diameter_m": np.concatenate([[d for *_, d in near_rover], rng.uniform(4, 12, len(far))]),
                         "sigma_xy_m": 0.2})


@pytest.fixture(scope="module")
def world() -> pd.DataFrame:
    return _world()


@pytest.fixture(scope="module")
def catalog_dir(tmp_path_factory, world):
    out = tmp_path_factory.mktemp("standin") / "catalog"
    write_catalog(world, out, site_crs(177.6, -45.46), extent_m=(-500.0, -500.0, 500.0, 500.0),
                  config=CatalogConfig(tile_size_m=250.0))
    return out


@pytest.fixture(scope="module")
def scan(world) -> np.ndarray:
    rover = map_to_rover(TRUE_POSE, world[["x_m", "y_m"]].to_numpy())
    near = np.hypot(rover[:, 0], rover[:, 1]) < 40.0
    craters = [(x, y, d, 0.2 * d) for (x, y), d in zip(rover[near], world.diameter_m[near])]
    return lidar_scan(craters, seed=7)


@pytest.mark.parametrize(("estimator", "max_err_m"), [("pf", 0.8), ("parametric", 1.1)])
def test_one_cycle_pulls_a_wrong_prior_to_the_truth(catalog_dir, scan, estimator, max_err_m):
    prior = Pose(TRUE_POSE.x + 1.2, TRUE_POSE.y - 0.9, TRUE_POSE.heading + np.deg2rad(1.0))
    loc = Localizer(catalog_dir, prior, SIGMA, LocalizerConfig(estimator=estimator, seed=3))
    before = np.hypot(prior.x - TRUE_POSE.x, prior.y - TRUE_POSE.y)
    for _ in range(3):
        res = loc.step((0.0, 0.0, 0.0), scan=scan)
    err = np.hypot(res.estimate.pose.x - TRUE_POSE.x, res.estimate.pose.y - TRUE_POSE.y)
    assert len(res.detections) >= 2
    assert np.count_nonzero(res.detections.catalog_id >= 0) >= 2      # prior-guided fits name catalog craters
    assert err < 0.75 * before and err < max_err_m
    assert res.cycle_ms > 0


def test_bad_input_and_empty_scans(catalog_dir, scan):
    loc = Localizer(catalog_dir, TRUE_POSE, SIGMA)
    with pytest.raises(ValueError, match="odometry"):
        loc.step((np.nan, 0.0, 0.0), scan=scan)
    with pytest.raises(ValueError, match="either scan or stereo"):
        loc.step((0.0, 0.0, 0.0), scan=scan, stereo=(scan, scan, {}))
    for bad in (np.zeros((0, 3)), np.full((500, 3), np.nan), None):
        res = loc.step((1.0, 0.0, 0.0), scan=bad)
        assert len(res.detections) == 0 and np.isfinite(res.estimate.pose.x)


def test_window_reloads_when_the_rover_leaves_it(catalog_dir):
    cfg = LocalizerConfig(window_half_m=100.0, reload_margin_m=30.0)
    loc = Localizer(catalog_dir, TRUE_POSE, SIGMA, cfg)
    first = loc.window
    res = loc.step((0.0, 0.0, 0.0))
    assert not res.window_reloaded
    res = loc.step((150.0, 0.0, 0.0))            # far outside the loaded window
    assert res.window_reloaded and loc.window != first
    assert loc.window[0] < res.estimate.pose.x < loc.window[2]


def test_missing_tile_and_missing_catalog(tmp_path, catalog_dir, scan):
    damaged = tmp_path / "catalog"
    shutil.copytree(catalog_dir, damaged)
    for tile in damaged.glob("tile_id=*"):
        shutil.rmtree(tile)                      # every tile file gone: the manifest remains
    loc = Localizer(damaged, TRUE_POSE, SIGMA)
    assert len(loc.cmap) == 0
    res = loc.step((0.5, 0.0, 0.0), scan=scan)
    assert np.isfinite(res.estimate.pose.x)
    with pytest.raises(FileNotFoundError, match="manifest"):
        Localizer(tmp_path / "nowhere", TRUE_POSE, SIGMA)
