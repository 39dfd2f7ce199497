"""``pipelines.bench.onboard_traverses``: the paper's drives are well formed and bad CLI input is one clear line."""
from __future__ import annotations

import pytest

from pipelines.bench import onboard_traverses
from pipelines.bench.onboard_traverses import DRIVES, main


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
    (tmp_path / "demo" / "site").mkdir(parents=True)
    (tmp_path / "demo" / "site" / "site.json").write_text("{}")
    (tmp_path / "demo" / "catalog").mkdir()
    (tmp_path / "demo" / "catalog" / "manifest.json").write_text("{}")
    ran = []
    monkeypatch.setattr(onboard_traverses, "run_traverse", lambda site, config, root, out_dir: ran.append(site) or {})
    out = onboard_traverses.run_drives(None, ["apollo", "multi_tile"], tmp_path)
    assert ran == ["demo"] and "make map SITE=loop2k" in out["multi_tile"]["skipped"]
    with pytest.raises(FileNotFoundError, match="make map SITE=loop2k"):
        onboard_traverses.run_drives(None, ["multi_tile"], tmp_path)
