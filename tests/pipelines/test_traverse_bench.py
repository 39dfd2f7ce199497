"""``pipelines.bench.onboard_traverses``: the paper's drives are well formed and bad CLI input is one clear line."""
from __future__ import annotations

import pytest

from pipelines.bench import onboard_traverses
from pipelines.bench.onboard_traverses import DRIVES, main


def _fake_built_site(root, name):
    """The marker files ``check_built`` looks for, as if ``make map SITE=name`` had run under ``root``."""
    (root / name / "site").mkdir(parents=True)
    (root / name / "site" / "site.json").write_text("{}")
    (root / name / "catalog").mkdir()
    (root / name / "catalog" / "manifest.json").write_text("{}")


def test_drives_match_the_paper_geometry():
    assert (DRIVES["rumker"].steps, DRIVES["rumker"].step_m) == (50, 1.0)
    assert (DRIVES["apollo"].steps, DRIVES["apollo"].step_m) == (20, 1.0)
    assert DRIVES["rsim"].step_m == 10.0 and DRIVES["rsim"].turn_sigma_deg == 5.0
    assert DRIVES["multi_tile"].steps * DRIVES["multi_tile"].step_m == pytest.approx(2000.0)
    assert len({d.seed for d in DRIVES.values()}) == len(DRIVES)      # each drive its own held-out seed


def test_bad_drive_name_and_missing_site_exit_2(tmp_path, capsys):
    assert main(["--drives", "moon", "--build-root", str(tmp_path)]) == 2
    assert "--drives" in capsys.readouterr().err
    assert main(["--drives", "apollo", "--site", "absent", "--build-root", str(tmp_path)]) == 2
    assert "make map SITE=absent" in capsys.readouterr().err


def test_drive_on_an_unbuilt_site_is_skipped_when_others_can_run(tmp_path, monkeypatch):
    _fake_built_site(tmp_path, "demo")
    ran = []
    monkeypatch.setattr(onboard_traverses, "run_traverse", lambda site, config, root, out_dir: ran.append(site) or {})
    out = onboard_traverses.run_drives(None, ["apollo", "multi_tile"], tmp_path)
    assert ran == ["demo"] and "make map SITE=loop2k" in out["multi_tile"]["skipped"]
    with pytest.raises(FileNotFoundError, match="make map SITE=loop2k"):
        onboard_traverses.run_drives(None, ["multi_tile"], tmp_path)


def test_repeats_use_new_seeds_and_pool_per_sensor_and_localizer(tmp_path, monkeypatch):
    _fake_built_site(tmp_path, "demo")
    seeds = []

    def fake(site, config, root, out_dir):
        seeds.append(config.seed)
        err = float(len(seeds))                       # 1, 2, 3 m for the three repeats
        metrics = {"position_err_median_m": err, "position_err_p997_m": 2 * err, "heading_err_p997_deg": err,
                   "dead_reckoning_final_m": 5.0}
        return {"lidar": {"pf": metrics}}

    monkeypatch.setattr(onboard_traverses, "run_traverse", fake)
    monkeypatch.setattr(onboard_traverses, "format_traverse_table", lambda summary: "")
    out = onboard_traverses.run_drives(None, ["apollo"], tmp_path, repeats=3)
    base = DRIVES["apollo"].seed
    assert seeds == [base, base + 100, base + 200]
    assert {"apollo", "apollo_r1", "apollo_r2", "apollo_pooled"} <= set(out)
    pooled = out["apollo_pooled"]["lidar"]["pf"]
    assert pooled["position_err_median_m"]["median"] == 2.0 and pooled["position_err_p997_m"]["max"] == 6.0
    assert out["apollo_pooled"]["n_runs"] == 3 and "stereo" not in out["apollo_pooled"]
    assert main(["--drives", "apollo", "--repeats", "0", "--build-root", str(tmp_path)]) == 2


def test_seed_offset_shifts_every_seed_and_the_output_folder(tmp_path, monkeypatch):
    _fake_built_site(tmp_path, "demo")
    calls = []
    monkeypatch.setattr(onboard_traverses, "run_traverse",
                        lambda site, config, root, out_dir: calls.append((config.seed, out_dir)) or {})
    monkeypatch.setattr(onboard_traverses, "format_traverse_table", lambda summary: "")
    onboard_traverses.run_drives(None, ["apollo"], tmp_path, repeats=2, seed_offset=10000)
    base = DRIVES["apollo"].seed
    assert [seed for seed, _ in calls] == [base + 10000, base + 10100]
    assert [out.relative_to(tmp_path).as_posix() for _, out in calls] == [
        "demo/traverse_bench_s10000/apollo", "demo/traverse_bench_s10000/apollo_r1"]


def test_lidar_override_reaches_every_drive_and_keeps_its_own_folder(tmp_path, monkeypatch, capsys):
    _fake_built_site(tmp_path, "demo")
    calls = []
    monkeypatch.setattr(onboard_traverses, "run_traverse",
                        lambda site, config, root, out_dir: calls.append((config.lidar_model, out_dir)) or {})
    monkeypatch.setattr(onboard_traverses, "format_traverse_table", lambda summary: "")
    onboard_traverses.run_drives(None, ["apollo"], tmp_path, lidar_model="hdl64", seed_offset=10000)
    onboard_traverses.run_drives(None, ["apollo"], tmp_path)
    assert [(model, out.relative_to(tmp_path).as_posix()) for model, out in calls] == [
        ("hdl64", "demo/traverse_bench_hdl64_s10000/apollo"), ("hdl32", "demo/traverse_bench/apollo")]
    with pytest.raises(SystemExit):
        main(["--drives", "apollo", "--lidar", "vlp16", "--build-root", str(tmp_path)])
    assert "vlp16" in capsys.readouterr().err
