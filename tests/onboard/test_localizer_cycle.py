"""``onboard.Localizer``: one cycle from odometry + lidar scan to pose, tile handling and bad input.

The catalog here is a STAND-IN built from the test world's own truth (written with the ground writer into a
temporary directory); the pipelines localize against the catalog that ``make map`` builds.
"""
from __future__ import annotations

import shutil
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest
from test_detect_synthetic import lidar_scan

from catalog.crs import site_crs
from catalog.db import write_catalog
from catalog.db.writer import CatalogConfig
from onboard import CraterMap, Estimate, Pose
from onboard.detect.types import CraterDetections
from onboard.geometry import map_to_rover
from onboard.localizer import (GateConfig, IntegrityConfig, Localizer, LocalizerConfig, RecoveryConfig,
                              gate_detections)
from onboard.tiles import TileCache, TileCatalog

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


def _estimate(pose: Pose, std_m: float, std_deg: float) -> Estimate:
    return Estimate(pose, np.diag([std_m**2, std_m**2, np.deg2rad(std_deg) ** 2]), "tracking")


def _dets(rows: list[tuple[float, float, float, float]]) -> CraterDetections:
    return CraterDetections.from_rows([{"x_forward_m": x, "y_left_m": y, "diameter_m": d, "sigma_m": s,
                                        "confidence": 1.0} for x, y, d, s in rows])


def test_gate_keeps_catalog_craters_and_drops_the_unexplained():
    cmap = CraterMap([10.0, 0.0], [0.0, 20.0], [8.0, 6.0], sigma=[0.2, 0.2])
    dets = _dets([(10.6, 0.3, 7.5, 0.5),      # the 8 m crater, 0.7 m off: kept
                  (0.0, -20.0, 6.0, 0.5),     # nothing there: dropped
                  (20.4, 0.0, 6.0, 0.5)])     # nothing there either while the rover faces east
    pose = Pose(0.0, 0.0, 0.0)
    assert gate_detections(dets, _estimate(pose, 0.3, 0.5), cmap, GateConfig()).tolist() == [True, False, False]
    # turned left by 90 deg, the third detection lands on the 6 m crater; a 2x diameter mismatch is refused
    turned = Pose(0.0, 0.0, np.pi / 2)
    assert gate_detections(dets, _estimate(turned, 0.3, 0.5), cmap, GateConfig())[2]
    assert not gate_detections(_dets([(20.0, 0.0, 12.5, 0.5)]), _estimate(turned, 0.3, 0.5), cmap, GateConfig())[0]
    # a wide prediction widens the gate
    far = _dets([(10.0, 6.0, 8.0, 0.5)])
    assert not gate_detections(far, _estimate(pose, 0.3, 0.5), cmap, GateConfig())[0]
    assert gate_detections(far, _estimate(pose, 3.0, 0.5), cmap, GateConfig())[0]
    assert not gate_detections(far, _estimate(pose, 3.0, 0.5), CraterMap([], [], []), GateConfig()).any()


def test_tile_cache_reads_only_tiles_coming_into_range(catalog_dir, world):
    cache = TileCache(TileCatalog(catalog_dir))           # 250 m tiles over -500..500 m
    first = cache.window((-100.0, -100.0, 100.0, 100.0))
    assert cache.tile_ids and cache.reads == len(cache.tile_ids) == 4
    inside = (world.x_m.abs() <= 100) & (world.y_m.abs() <= 100)
    assert len(first["x"]) == int(inside.sum())
    cache.window((-90.0, -90.0, 110.0, 110.0))           # same four tiles: nothing read
    assert cache.reads == 4
    cache.window((160.0, -100.0, 360.0, 100.0))          # moved east: two tiles kept, two read, two released
    assert cache.reads == 6 and len(cache.tile_ids) == 4


def test_recovery_restarts_wide_after_unexplained_scans(catalog_dir):
    cfg = LocalizerConfig(recovery=RecoveryConfig(max_rejected_scans=2))
    loc = Localizer(catalog_dir, TRUE_POSE, SIGMA, cfg)
    nowhere = _dets([(15.0, 15.0, 30.0, 0.5), (-15.0, 12.0, 25.0, 0.5)])   # no catalog crater of such size
    loc._detect = lambda *args: nowhere
    first = loc.step((1.0, 0.0, 0.0), scan=np.zeros((0, 3)))
    assert not first.recovered and not first.used.any() and first.estimate.status == "tracking"
    second = loc.step((1.0, 0.0, 0.0), scan=np.zeros((0, 3)))
    assert second.recovered and second.estimate.status == "lost"


def test_integrity_evidence_is_negative_for_explained_and_positive_for_unexplained_detections():
    cfg = IntegrityConfig()
    assert cfg.evidence(3, 0) < 0.0 < cfg.evidence(0, 1)
    assert cfg.evidence(0, 0) == 0.0
    assert cfg.evidence(2, 1) == pytest.approx(2 * cfg.evidence(1, 0) + cfg.evidence(0, 1))


@pytest.mark.parametrize("estimator", ["pf", "parametric"])
def test_integrity_monitor_widens_a_belief_that_explains_nothing_and_leaves_a_good_one(catalog_dir, scan,
                                                                                      estimator):
    # recovery off, so only the integrity monitor can react; the gate off, so that detections no catalog crater
    # explains reach the estimator (used), which leaves them to clutter
    cfg = LocalizerConfig(estimator=estimator, seed=2, recovery=RecoveryConfig(enabled=False),
                          gate=GateConfig(enabled=False))
    good = Localizer(catalog_dir, TRUE_POSE, SIGMA, cfg)
    assert not any(good.step((0.0, 0.0, 0.0), scan=scan).widened for _ in range(4))

    nowhere = _dets([(15.0, 15.0, 30.0, 0.5), (-15.0, 12.0, 25.0, 0.5)])   # 3.4 nats of evidence per scan
    lost = Localizer(catalog_dir, TRUE_POSE, SIGMA, cfg)
    lost._detect = lambda *args: nowhere
    results = [lost.step((0.0, 0.0, 0.0), scan=np.zeros((0, 3))) for _ in range(3)]
    assert all(r.used.all() for r in results)
    assert [r.widened for r in results] == [False, True, False]     # the sum restarts after widening
    assert results[1].estimate.position_std_m >= cfg.integrity.inflate_sigma_m

    # gated-out detections (craters the catalog lacks, as far as the gate can tell) are no evidence
    gated = Localizer(catalog_dir, TRUE_POSE, SIGMA, replace(cfg, gate=GateConfig()))
    gated._detect = lambda *args: nowhere
    assert not any(gated.step((0.0, 0.0, 0.0), scan=np.zeros((0, 3))).widened for _ in range(3))

    off = Localizer(catalog_dir, TRUE_POSE, SIGMA, replace(cfg, integrity=IntegrityConfig(enabled=False)))
    off._detect = lambda *args: nowhere
    assert not any(off.step((0.0, 0.0, 0.0), scan=np.zeros((0, 3))).widened for _ in range(3))


def test_look_pan_turns_the_mast_to_the_catalog_craters_at_the_predicted_pose(catalog_dir):
    """Two catalog craters are in reach, the 7 m one 21 deg to the left and the 5 m one 60 deg to the right; after
    a 50 deg turn to the left the 5 m crater is behind the mast's range of pans and the 7 m one 29 deg right."""
    loc = Localizer(catalog_dir, TRUE_POSE, SIGMA)
    before = loc.estimate().pose
    assert loc.look_pan((0.0, 0.0, 0.0)) in (15.0, -60.0)
    assert loc.look_pan((0.0, 0.0, np.radians(50.0))) == -30.0
    assert loc.estimate().pose == before               # looking does not move the belief
    with pytest.raises(ValueError, match="odometry"):
        loc.look_pan((np.nan, 0.0, 0.0))


def test_sightings_of_catalog_craters_are_counted_and_passed_to_the_estimator(catalog_dir, scan, monkeypatch):
    """Each used prior-guided detection counts as one more sighting of its catalog crater; the estimator gets the
    1-based count of every detection (0 for detections not matched to a catalog crater)."""
    loc = Localizer(catalog_dir, TRUE_POSE, SIGMA, LocalizerConfig(estimator="pf"))
    passed = []
    update = loc.estimator.update
    monkeypatch.setattr(loc.estimator, "update",
                        lambda det, sightings=None: passed.append(np.copy(sightings)) or update(det, sightings))
    first = loc.step((0.0, 0.0, 0.0), scan=scan)
    fitted = first.detections.catalog_id[first.used & (first.detections.catalog_id >= 0)]
    assert len(fitted) >= 2 and sorted(loc.sightings) == sorted(int(i) for i in fitted)
    assert set(loc.sightings.values()) == {1} and np.all(passed[0][passed[0] > 0] == 1)
    second = loc.step((0.0, 0.0, 0.0), scan=scan)
    seen = set(fitted.tolist())
    expected = [(2 if int(i) in seen else 1) if i >= 0 else 0
                for i in second.detections.select(second.used).catalog_id]
    assert passed[1].tolist() == expected and expected.count(2) >= 2     # the same craters, sighted again
