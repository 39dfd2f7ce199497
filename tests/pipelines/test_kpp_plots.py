"""``pipelines.bench.onboard_plots``: the KPP figure is drawn from bench JSON and bad input is one clear line."""
from __future__ import annotations

import json

import cv2
import pytest

from pipelines.bench.onboard_plots import main, plot_kpp


def _kpp(pd_near: float) -> dict:
    """A two-diameter, two-range KPP section shaped like ``make bench-onboard``'s."""
    cell = lambda pd: {"pd": pd, "guided": {"pd": min(1.0, pd + 0.1)}}  # noqa: E731
    cells = {f"D={d:g},r={r:g}": cell(pd_near if r == 5 else pd_near / 2) for d in (5, 10) for r in (5, 15)}
    return {"lidar": {"cells": cells}}


def test_plot_kpp_draws_one_png_for_several_runs(tmp_path):
    out = tmp_path / "kpp.png"
    plot_kpp({"HDL-32E": _kpp(0.8), "HDL-64E": _kpp(1.0)}, out)
    image = cv2.imread(str(out))
    assert image is not None and image.shape[0] > 200 and image.shape[1] > 600
    assert [p.name for p in tmp_path.iterdir()] == ["kpp.png"]         # written atomically: no temp file left
    with pytest.raises(ValueError, match="no lidar or stereo"):
        plot_kpp({"empty": {}}, tmp_path / "none.png")


def test_cli_reads_bench_json_and_rejects_bad_arguments(tmp_path, capsys):
    bench = tmp_path / "onboard_kpp.json"
    bench.write_text(json.dumps({"kpp": _kpp(0.9)}))
    assert main([str(tmp_path / "a.png"), f"run={bench}"]) == 0 and (tmp_path / "a.png").is_file()
    assert main([str(tmp_path / "b.png"), str(bench)]) == 2
    assert "expected LABEL=PATH" in capsys.readouterr().err
    (tmp_path / "broken.json").write_text("{")
    assert main([str(tmp_path / "c.png"), f"x={tmp_path / 'broken.json'}"]) == 2
    assert "broken.json" in capsys.readouterr().err and not (tmp_path / "c.png").exists()


def test_bench_onboard_writes_the_kpp_json_and_its_figure(tmp_path):
    """``make bench-onboard``'s CLI on one small cell: the JSON has the per-cell table and the PNG sits beside it."""
    from pipelines.bench.onboard import main as bench_main

    out = tmp_path / "onboard_kpp.json"
    assert bench_main(["--quick", "--sensors", "lidar", "--diameters", "5", "--ranges", "5", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["config"]["lidar_model"] == "hdl32"
    cell = result["kpp"]["lidar"]["cells"]["D=5,r=5"]
    assert cell["n"] == 2 and 0.0 <= cell["pd"] <= 1.0 and "guided" in cell
    assert cv2.imread(str(out.with_suffix(".png"))) is not None
