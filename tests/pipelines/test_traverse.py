"""``pipelines.traverse``: the closed-loop run end to end on a tiny synthetic site.

The catalog is a STAND-IN written from the site's truth table in the test's temporary build root; the real
pipeline reads the catalog that ``make map`` built.
"""
from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from catalog.crs import site_crs
from catalog.db import write_catalog
from onboard.pointing import PointingConfig
from pipelines.traverse import TraverseRunConfig, main, run_traverse
from sim.descent import DescentConfig
from sim.site import SiteConfig, load_terrain, make_site
from sim.traverse import TraverseConfig, simulate_path

KEYS = {"position_err_median_m", "position_err_p997_m", "heading_err_p997_deg", "dead_reckoning_final_m",
        "distance_m", "cycle_ms_median"}
DIAGNOSTICS = {"fix_step", "heading_err_p997_after_fix_deg", "heading_bound_3sigma_median_deg", "tile_reads",
               "recoveries", "window_reloads", "used_per_step", "converged_step", "position_err_p997_converged_m"}


@pytest.fixture(scope="module")
def build_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("build")
    cfg = SiteConfig(size_m=120.0, res_m=0.25, nac_res_m=0.5, nac_coarse_res_m=1.25, dtm_res_m=2.0, seed=11,
                     descent=DescentConfig(n_frames=1, altitude_end_m=100.0))
    make_site(root / "tiny" / "site", cfg)
    truth = pd.read_parquet(root / "tiny" / "site" / "truth" / "craters.parquet")
    standin = truth[truth.diameter_m >= 3.0][["x_m", "y_m", "diameter_m", "depth_m"]].assign(sigma_xy_m=0.2)
    write_catalog(standin, root / "tiny" / "catalog", site_crs(cfg.lon0_deg, cfg.lat0_deg),
                  extent_m=(-60.0, -60.0, 60.0, 60.0))
    return root


@pytest.mark.parametrize("sensors", [("lidar",), pytest.param(("lidar", "stereo"), marks=pytest.mark.slow)])
def test_traverse_writes_summary_and_plots(build_root, sensors):
    cfg = TraverseRunConfig(steps=3, step_m=2.0, sensors=sensors)
    summary = run_traverse("tiny", cfg, build_root=build_root)
    out = build_root / "tiny" / "traverse"
    on_disk = json.loads((out / "summary.json").read_text())
    for sensor in sensors:
        for loc in ("pf", "parametric"):
            m = on_disk[sensor][loc]
            assert KEYS | DIAGNOSTICS <= set(m)
            assert 0 <= m["position_err_median_m"] <= m["position_err_p997_m"] < 20.0
            assert m["tile_reads"] >= 1 and 0 <= m["fix_step"] <= cfg.steps + 1
            if m["position_err_p997_converged_m"] is None:
                assert m["converged_step"] == cfg.steps + 1
            else:
                assert m["converged_step"] <= cfg.steps and 0 <= m["position_err_p997_converged_m"] < 20.0
            # the bound can only be looser than the prior grown by the odometry heading noise of every step
            # (drift per metre, and the turn-proportional term for turns up to 3 sigma)
            per_step = np.hypot(cfg.step_m * cfg.heading_noise_deg_per_m, cfg.odometry_drift * 3 * cfg.turn_sigma_deg)
            grown = np.sqrt(cfg.prior_sigma_deg ** 2 + cfg.steps * per_step ** 2)
            assert 0 < m["heading_bound_3sigma_median_deg"] <= 3 * grown + 1e-6
            assert 5.0 < m["distance_m"] < 7.0
    assert summary["lidar"]["pf"] == on_disk["lidar"]["pf"]
    steps = pd.read_csv(out / "steps_lidar_pf.csv")
    assert len(steps) == cfg.steps + 1
    assert (steps.position_nees >= 0).all() and (steps.position_std_m > 0).all()
    # the stand-in catalog is the truth, so what the gate let in lies on catalog craters under the true pose
    assert (steps.n_used_unexplained <= steps.n_used).all() and steps.n_used.sum() > steps.n_used_unexplained.sum()
    assert steps.n_matched.ge(0).all() and not steps.widened.any()
    for png in ("traverse.png", "error_vs_distance.png"):
        assert (out / png).stat().st_size > 10_000


def test_missing_catalog_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="make map SITE=absent"):
        run_traverse("absent", TraverseRunConfig(steps=1), build_root=tmp_path)
    with pytest.raises(ValueError, match="sensors"):
        TraverseRunConfig(sensors=("radar",))
    with pytest.raises(ValueError, match="stereo_pan_deg"):
        TraverseRunConfig(stereo_pan_deg=())


def test_cli_rejects_bad_pan_angles(build_root, capsys):
    assert main(["--site", "tiny", "--build-root", str(build_root), "--stereo-pan-deg=-30,left"]) == 2
    assert "--stereo-pan-deg" in capsys.readouterr().err


def test_straight_course_from_a_given_start_into_out_dir(build_root, tmp_path):
    cfg = TraverseRunConfig(steps=2, step_m=1.5, turn_sigma_deg=0.0, course_deg=90.0, start=(-10.0, -5.0, 90.0),
                            sensors=("lidar",), localizers=("pf",))
    summary = run_traverse("tiny", cfg, build_root=build_root, out_dir=tmp_path / "drive")
    poses = pd.read_parquet(tmp_path / "drive" / "sim" / "poses.parquet")
    assert poses.x_m.to_numpy() == pytest.approx([-10.0] * 3)
    assert poses.y_m.to_numpy() == pytest.approx([-5.0, -3.5, -2.0])
    assert summary["lidar"]["pf"]["distance_m"] == pytest.approx(3.0)
    assert (tmp_path / "drive" / "summary.json").is_file()


def test_waypoint_drive_visits_each_waypoint(build_root):
    terrain = load_terrain(build_root / "tiny" / "site")
    waypoints = ((20.0, -20.0), (20.0, 20.0))
    cfg = TraverseConfig(steps=40, step_m=2.0, turn_sigma_deg=2.0, start=(-20.0, -20.0, 0.0), waypoints=waypoints)
    poses = simulate_path(terrain, cfg, seed=5)
    for wx, wy in waypoints:
        assert np.hypot(poses.x_m - wx, poses.y_m - wy).min() < 3.0
    with pytest.raises(ValueError, match="waypoints"):
        TraverseConfig(waypoints=((1.0,),))


def test_catalog_pointing_renders_each_chosen_pan_once(build_root, tmp_path):
    """With catalog pointing the stereo pairs are rendered at the pans the localizers choose, cached, and a re-run
    of the same drive renders nothing new; a changed drive gets its own cache."""
    from pipelines.traverse import simulate_drive
    from pipelines.traverse_frames import SensorFrames

    cfg = TraverseRunConfig(steps=2, step_m=2.0, sensors=("stereo",), localizers=("pf",), stereo_pointing="catalog")
    out = tmp_path / "drive"
    summary = run_traverse("tiny", cfg, build_root=build_root, out_dir=out)
    steps = pd.read_csv(out / "steps_stereo_pf.csv")
    pans = set(PointingConfig().pans_deg)
    assert len(steps) == 3 and set(steps.pan_deg) <= pans
    assert KEYS <= set(summary["stereo"]["pf"])
    assert not (out / "sim" / "stereo").exists()          # nothing logged at a fixed pan
    site = build_root / "tiny" / "site"
    poses = pd.read_parquet(out / "sim" / "poses.parquet")
    frames = SensorFrames(site, out / "sim", poses, cfg.seed)
    for step, pan in zip(steps.step, steps.pan_deg):
        left, right, calib = frames.stereo_at(int(step), float(pan))["stereo"]
        assert left.shape == right.shape and calib["pan_deg"] == pytest.approx(pan)
    assert frames.rendered == 0
    other = simulate_drive(site, tmp_path / "other", replace(cfg, seed=cfg.seed + 1))
    assert SensorFrames(site, tmp_path / "other", other, cfg.seed + 1).cache_dir.name != frames.cache_dir.name
    rebuilt = tmp_path / "rebuilt_site"                    # the same drive over sites built differently
    shutil.copytree(site, rebuilt)
    keys = {frames.cache_dir.name}
    for terrain in ("terrain A", "terrain B"):
        (rebuilt / "stage.json").write_text(json.dumps({"digest": terrain}))   # the site stage's output digest
        keys.add(SensorFrames(rebuilt, out / "sim", poses, cfg.seed).cache_dir.name)
    assert len(keys) == 3
    with pytest.raises(ValueError, match="stereo_pointing"):
        TraverseRunConfig(stereo_pointing="sun")
    default = TraverseRunConfig()
    assert default.stereo_pointing == "panorama" and default.stereo_pan_deg == (-30.0, 0.0, 30.0)


def test_stereo_panorama_feeds_every_pan_of_a_step_before_moving_on(build_root, tmp_path):
    cfg = TraverseRunConfig(steps=1, step_m=2.0, sensors=("stereo",), localizers=("pf",),
                            stereo_pointing="panorama", stereo_pan_deg=(-30.0, 0.0, 30.0))
    out = tmp_path / "pano"
    summary = run_traverse("tiny", cfg, build_root=build_root, out_dir=out)
    steps = pd.read_csv(out / "steps_stereo_pf.csv")
    assert list(steps.n_frames) == [3, 3] and steps.pan_deg.isna().all()
    m = summary["stereo"]["pf"]
    assert m["cycle_ms_per_frame_median"] == pytest.approx(np.median(steps.cycle_ms / 3))
    cached = sorted(p.name for p in next((out / "sim" / "stereo_pan").iterdir()).iterdir())
    assert cached == ["+000.0", "+030.0", "-030.0"]
    assert len(list((out / "sim" / "stereo_pan").glob("*/+030.0/calib_*.json"))) == 2
    assert KEYS <= set(summary["stereo"]["pf"])
