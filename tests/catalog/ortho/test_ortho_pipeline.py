"""build_ortho end to end on a synthetic descent with known poses, texture and relief."""
from __future__ import annotations

import json
import logging
from dataclasses import replace

import numpy as np
import pytest
import rasterio
from rio_cogeo.cogeo import cog_validate
from scipy.ndimage import gaussian_filter, map_coordinates

from catalog.crs import is_lunar
from conftest import FAST

from catalog.ortho import OrthoConfig, build_ortho
from catalog.ortho.cameras import read_poses
from catalog.ortho.features import keypoint_counts
from pipelines.bench.ortho import pose_errors, registration_offsets


def _truth_on(raster_path, field, truth, blur_px=0.0):
    with rasterio.open(raster_path) as ds:
        data = ds.read(1)
        rows, cols = np.indices(data.shape)
        x, y = ds.transform @ (cols + 0.5, rows + 0.5)
    t = truth["transform"]
    src = gaussian_filter(truth[field], blur_px) if blur_px else truth[field]
    ref = map_coordinates(src, [(t.f - y) / t.a - 0.5, (x - t.c) / t.a - 0.5], order=1, cval=np.nan)
    return data, ref


def test_all_frames_registered_with_accurate_poses(built, scene):
    out, report = built
    root, _ = scene
    assert report["n_registered"] == report["n_frames"] == 6 and not report["partial"]
    est = read_poses(out / "cameras.json")
    errs = pose_errors(est, read_poses(root / "descent" / "cameras.json"))
    assert np.mean(errs["center_m"]) < 0.15
    assert np.mean(errs["attitude_deg"]) < 0.05
    assert report["control_rms_m"] < 0.5 and report["reprojection_rms_px"] < 0.5
    # frames 0 and 4 are posed on the orbital map (stride 4); the others get footprint-windowed control
    assert [f["posed_on_orbital_map"] for f in report["frames"]] == [True, False, False, False, True, False]
    assert all(f["n_control"] >= FAST.georegister.min_control_inliers for f in report["frames"])
    doc = json.loads((out / "cameras.json").read_text())
    assert {"name", "registered", "center_m", "q_world_to_cam", "intrinsics"} <= set(doc["frames"][0])


def test_outputs_are_lunar_cogs(built):
    out, report = built
    for name in ("ortho.tif", "dem.tif", "coverage.tif"):
        valid, errors, _ = cog_validate(str(out / name))
        assert valid, (name, errors)
        with rasterio.open(out / name) as ds:
            assert is_lunar(ds.crs.to_wkt())
    with rasterio.open(out / "ortho.tif") as ds:
        assert np.isclose(ds.res[0], OrthoConfig().mosaic.res_m)
    for name in ("report.json", "report.md", "trajectory.png"):
        assert (out / name).stat().st_size > 0


def test_ortho_aligns_with_the_true_texture_and_dem_matches_truth(built, scene):
    out, report = built
    _, truth = scene
    ortho, ref = _truth_on(out / "ortho.tif", "texture", truth, blur_px=1.0)
    ok = np.isfinite(ortho) & np.isfinite(ref)
    assert ok.mean() > 0.5
    assert np.corrcoef(ortho[ok], ref[ok])[0, 1] > 0.9
    shifts = registration_offsets(np.where(ok, ortho, np.nan), np.where(ok, ref, np.nan), tile_px=64)
    assert len(shifts.offsets) > 20 and len(shifts.rejected) <= 0.05 * len(shifts.offsets)
    assert np.sqrt(np.mean(np.sum(shifts.offsets ** 2, axis=1))) * 0.2 < 0.1  # metres
    dem, href = _truth_on(out / "dem.tif", "height", truth)
    ok = np.isfinite(dem) & np.isfinite(href)
    assert np.sqrt(np.mean((dem[ok] - href[ok]) ** 2)) < 0.5


def test_registration_with_control_residuals_above_threshold_is_rejected(built, scene):
    out, _ = built
    root, _ = scene
    strict = replace(FAST, georegister=replace(FAST.georegister, max_control_rms_m=0.01))
    with pytest.raises(ValueError, match=r"georegistration rejected: control residual RMS above 0.01 m in frames "
                                         r"frame_0000\.png"):
        build_ortho(root / "descent", root / "orbital" / "nac.tif", root / "orbital" / "dtm.tif", out, strict)


def test_sift_caps_are_honoured(built):
    out, _ = built
    counts = keypoint_counts(out / "work" / "database.db")
    assert max(counts.values()) <= FAST.features.max_num_features
    assert len(np.load(out / "work" / "orbital_features.npz")["xyz"]) <= FAST.georegister.orbital_max_features


def test_rerun_resumes_from_the_work_directory(built, scene, caplog):
    out, first = built
    root, _ = scene
    with caplog.at_level(logging.INFO, logger="catalog.ortho"):
        again = build_ortho(root / "descent", root / "orbital" / "nac.tif", root / "orbital" / "dtm.tif", out, FAST)
    assert any("resuming" in r.message for r in caplog.records)
    assert again["n_registered"] == first["n_registered"]
    assert abs(again["control_rms_m"] - first["control_rms_m"]) < 1e-6
