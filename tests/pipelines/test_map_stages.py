"""pipelines.stages (resumable atomic runner) and the merge / tiling helpers of the map pipeline."""
from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from pipelines.stage_config import MergeConfig
from pipelines.stage_detect import tile_grid
from pipelines.stage_merge import fuse_duplicates, merge_sources
from pipelines.stages import Stage, StageError, run_stages


def _writer(text: str, calls: list):
    def run(ctx):
        calls.append(ctx.name)
        (ctx.out_dir / "out.txt").write_text(text)
        return {"text": text}
    return run


def _reader(calls: list):
    def run(ctx):
        calls.append(ctx.name)
        (ctx.out_dir / "copy.txt").write_text((ctx.upstream("a") / "out.txt").read_text().upper())
    return run


def test_skip_rerun_and_downstream_invalidation(tmp_path):
    calls: list[str] = []
    stages = [Stage("a", _writer("x", calls), params={"p": 1}), Stage("b", _reader(calls), deps=("a",))]
    assert [r.status for r in run_stages(stages, tmp_path)] == ["ran", "ran"]
    assert [r.status for r in run_stages(stages, tmp_path)] == ["skipped", "skipped"]
    changed = [Stage("a", _writer("y", calls), params={"p": 2}), stages[1]]
    assert [r.status for r in run_stages(changed, tmp_path)] == ["ran", "ran"]
    assert (tmp_path / "b" / "copy.txt").read_text() == "Y"
    (tmp_path / "b" / "copy.txt").unlink()  # damaged output -> rerun
    assert [r.status for r in run_stages(changed, tmp_path)] == ["skipped", "ran"]
    record = json.loads((tmp_path / "a" / "stage.json").read_text())
    assert record["params"] == {"p": 2} and record["summary"] == {"text": "y"}
    assert calls == ["a", "b", "a", "b", "b"]


def test_failure_keeps_previous_outputs(tmp_path):
    ok = [Stage("a", _writer("x", [])), Stage("b", _reader([]), deps=("a",))]
    run_stages(ok, tmp_path)

    def boom(ctx):
        (ctx.out_dir / "partial.txt").write_text("half")
        raise OSError("disk on fire")

    with pytest.raises(StageError, match="stage 'b' failed: OSError: disk on fire"):
        run_stages([ok[0], Stage("b", boom, deps=("a",), params={"v": 2})], tmp_path)
    assert (tmp_path / "b" / "copy.txt").read_text() == "X"
    assert not (tmp_path / "b" / "partial.txt").exists() and not (tmp_path / ".b.tmp").exists()


def test_bad_stage_lists(tmp_path):
    with pytest.raises(ValueError, match="not earlier stages"):
        run_stages([Stage("b", _reader([]), deps=("a",))], tmp_path)
    with pytest.raises(ValueError, match="force: unknown"):
        run_stages([Stage("a", _writer("x", []))], tmp_path, force=("zzz",))
    with pytest.raises(StageError, match="stage 'a' failed.*nope.txt"):
        run_stages([Stage("a", _writer("x", []), inputs=(tmp_path / "nope.txt",))], tmp_path)


def test_tile_grid_covers_raster_once():
    tiles = tile_grid(300, 200, 128, 16)
    cover = np.zeros((300, 200), int)
    for t in tiles:
        cover[t.row0:t.row0 + t.rows, t.col0:t.col0 + t.cols] += 1
        w = t.read_window(300, 200)
        assert w.row_off >= 0 and w.col_off >= 0 and w.row_off + w.height <= 300 and w.col_off + w.width <= 200
    assert (cover == 1).all() and len(tiles) == 6


def test_fuse_duplicates_keeps_best_of_each_group():
    craters = pd.DataFrame({"x_m": [0.0, 0.4, 10.0, 10.2, 30.0], "y_m": [0.0, 0.1, 0.0, 0.0, 0.0],
                            "diameter_m": [4.0, 4.2, 6.0, 20.0, 5.0], "confidence": [0.5, 0.9, 0.8, 0.7, 0.6]})
    fused = fuse_duplicates(craters, MergeConfig())
    # the first pair fuses (keeps confidence 0.9); 6 m vs 20 m differ too much in size to be one crater
    assert sorted(fused.confidence.tolist()) == [0.6, 0.7, 0.8, 0.9]
    assert fused.loc[fused.confidence == 0.9, "n_fused"].item() == 2


def test_merge_prefers_high_resolution_inside_coverage():
    orbital = pd.DataFrame({"x_m": [0.0, 50.0, 0.0], "y_m": [0.0, 0.0, 5.0], "diameter_m": [5.0, 5.0, 100.0],
                            "confidence": 0.9, "source": "nac"})
    highres = pd.DataFrame({"x_m": [0.3, 2.0], "y_m": [0.0, 20.0], "diameter_m": [5.2, 1.0], "confidence": 0.5,
                            "source": "ortho"})

    def covered(x, y):
        return (np.abs(x) < 30) & (np.abs(y) < 30)

    merged = merge_sources(orbital, highres, covered, MergeConfig(highres_max_diameter_m=40.0))
    assert sorted(zip(merged.source, merged.diameter_m)) == [("nac", 5.0), ("nac", 100.0), ("ortho", 1.0),
                                                             ("ortho", 5.2)]


def test_fill_depths_keeps_detector_depths_and_fills_float32_columns(tmp_path):
    import rasterio
    from rasterio.transform import from_origin

    from catalog.crs import site_crs
    from pipelines.stage_config import DepthConfig
    from pipelines.stage_depth import fill_depths

    xs = np.arange(-50.0, 50.0, 0.5) + 0.25
    gx, gy = np.meshgrid(xs, xs[::-1])
    r2 = (gx ** 2 + gy ** 2) / 10.0 ** 2
    dem = np.where(r2 < 1, -4.0 * (1 - r2), 0.0).astype(np.float32)  # a 20 m bowl, 4 m deep
    path = tmp_path / "dem.tif"
    with rasterio.open(path, "w", driver="GTiff", width=200, height=200, count=1, dtype="float32",
                       crs=site_crs(0.0, 0.0).to_wkt(), transform=from_origin(-50, 50, 0.5, 0.5)) as dst:
        dst.write(dem, 1)
    craters = pd.DataFrame({"x_m": [0.0, 30.0, 0.0], "y_m": [0.0, 30.0, 0.0], "diameter_m": [20.0, 1.0, 20.0],
                            "depth_m": np.array([np.nan, np.nan, 2.5], np.float32)})
    out = fill_depths(craters, [(path, 0.1)], DepthConfig())
    assert out.depth_m[0] == pytest.approx(4.0, abs=0.2) and out.sigma_depth_m[0] == pytest.approx(0.1 * 2 ** 0.5)
    assert np.isnan(out.depth_m[1])  # 2 DEM pixels across: too small
    assert out.depth_m[2] == 2.5 and list(out.depth_source) == ["dem.tif", "", "detector"]


def test_code_change_reruns(tmp_path, monkeypatch):
    module = tmp_path / "mod_under_test.py"
    module.write_text("VALUE = 1\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    stages = [Stage("a", _writer("x", []), code=("mod_under_test",))]
    assert run_stages(stages, tmp_path / "b")[0].status == "ran"
    assert run_stages(stages, tmp_path / "b")[0].status == "skipped"
    module.write_text("VALUE = 2\n")
    assert run_stages(stages, tmp_path / "b")[0].status == "ran"
    with pytest.raises(StageError, match="no_such_module"):
        run_stages([Stage("a", _writer("x", []), code=("no_such_module",))], tmp_path / "b")


def test_merge_calibrates_sigma_xy_per_source_role():
    from catalog.db.position_sigma import ModelError, PositionSigmaModel

    orbital = pd.DataFrame({"x_m": [100.0], "y_m": [0.0], "diameter_m": [10.0], "sigma_xy_m": [0.3],
                            "confidence": 0.9, "source": "nac"})
    highres = pd.DataFrame({"x_m": [0.0], "y_m": [0.0], "diameter_m": [10.0], "sigma_xy_m": [0.0],
                            "confidence": 0.9, "source": "ortho"})
    model = PositionSigmaModel(orbital=ModelError(0.4, 0.0), highres=ModelError(0.0, 0.05))
    merged = merge_sources(orbital, highres, lambda x, y: np.abs(x) < 30, MergeConfig(), sigma_model=model)
    assert dict(zip(merged.source, merged.sigma_xy_m)) == pytest.approx({"nac": 0.5, "ortho": 0.5})


def test_each_stage_hashes_the_library_code_it_runs():
    """Editing the code a stage's body calls reruns it: the modules of those functions are in its ``code``."""
    from catalog.db import write_catalog
    from catalog.detect.measure import dtm_depths
    from onboard.tiles import TileCatalog
    from pipelines.map import build_stages
    from pipelines.stage_config import load_map_config
    from pipelines.stage_depth import fill_depths
    from pipelines.stage_merge import merge_sources
    from pipelines.stage_ortho import fully_covered

    code = {stage.name: stage.code for stage in build_stages(load_map_config("demo"), cluster=None)}
    runs = {"depth": (fill_depths, dtm_depths), "merge": (merge_sources, fully_covered),
            "catalog": (write_catalog, TileCatalog)}   # validate_catalog reads the tiles back through onboard.tiles
    for stage, functions in runs.items():
        for function in functions:
            module = function.__module__
            assert any(module == c or module.startswith(c + ".") for c in code[stage]), (stage, module)
    assert len(set(code["ortho"])) == len(code["ortho"])
