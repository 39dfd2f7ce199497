"""Bad input gives one clear error naming the input or the frames; partial reconstructions are reported."""
from __future__ import annotations

import json
import shutil

import pytest
from conftest import FAST
from ortho_scene import SceneConfig, make_scene

from catalog.__main__ import main
from catalog.ortho import build_ortho

TINY = SceneConfig(size_m=160.0, n_frames=4, alt_top_m=120.0, alt_bottom_m=60.0, image_px=256)


def _run(site, out, orbital=None):
    return build_ortho(site / "descent", orbital or site / "orbital" / "nac.tif", site / "orbital" / "dtm.tif", out,
                       FAST)


def test_dtm_in_another_crs_is_rejected(tmp_path):
    make_scene(tmp_path, seed=1, cfg=TINY, dtm_crs="EPSG:32633")
    with pytest.raises(ValueError, match=r"dtm\.tif \(--dtm\).*not lunar"):
        _run(tmp_path, tmp_path / "out")


def test_blank_frames_are_named(tmp_path):
    make_scene(tmp_path, seed=1, cfg=TINY, blank_frames=(1, 2))
    with pytest.raises(ValueError, match=r"frame_0001\.png, frame_0002\.png"):
        _run(tmp_path, tmp_path / "out")


def test_frames_that_match_nowhere_on_the_orbital_map(tmp_path):
    make_scene(tmp_path / "a", seed=1, cfg=TINY)
    make_scene(tmp_path / "b", seed=2, cfg=TINY)
    with pytest.raises(ValueError, match=r"none of the 4 reconstructed frames matched the orbital image"):
        _run(tmp_path / "a", tmp_path / "out", orbital=tmp_path / "b" / "orbital" / "nac.tif")


def test_frames_without_overlap(tmp_path):
    one = SceneConfig(size_m=120.0, n_frames=1, alt_top_m=80.0, alt_bottom_m=80.0, image_px=256)
    site = tmp_path / "mixed"
    (site / "descent").mkdir(parents=True)
    frames = []
    for seed in (1, 2, 3):
        make_scene(tmp_path / f"s{seed}", seed=seed, cfg=one)
        shutil.copy(tmp_path / f"s{seed}" / "descent" / "frame_0000.png", site / "descent" / f"frame_{seed:04d}.png")
        frames.append(json.loads((tmp_path / f"s{seed}" / "descent" / "cameras.json").read_text()))
    (site / "descent" / "cameras.json").write_text(json.dumps(frames[0]))
    shutil.copytree(tmp_path / "s1" / "orbital", site / "orbital")
    with pytest.raises(ValueError, match=r"no pair of frames with enough overlap"):
        _run(site, tmp_path / "out")


def test_partial_reconstruction_is_reported(tmp_path):
    make_scene(tmp_path / "a", seed=4, cfg=TINY)
    make_scene(tmp_path / "b", seed=5, cfg=SceneConfig(size_m=160.0, n_frames=1, alt_top_m=90.0,
                                                       alt_bottom_m=90.0, image_px=256))
    shutil.copy(tmp_path / "b" / "descent" / "frame_0000.png", tmp_path / "a" / "descent" / "frame_0009.png")
    report = _run(tmp_path / "a", tmp_path / "out")
    assert report["partial"] and report["unregistered"] == ["frame_0009.png"]
    assert report["n_registered"] == 4
    doc = json.loads((tmp_path / "out" / "cameras.json").read_text())
    assert [f["registered"] for f in doc["frames"]] == [True] * 4 + [False]


def test_cli_prints_one_line_error_and_exits_2(tmp_path, capsys):
    code = main(["ortho", "--frames", str(tmp_path / "nope"), "--orbital", "x.tif", "--dtm", "y.tif",
                 "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip()
    assert code == 2 and err.count("\n") == 0 and "nope" in err and "not found" in err
