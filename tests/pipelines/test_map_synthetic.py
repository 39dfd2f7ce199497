"""``make map`` + ``make qa`` on a small synthetic site with the real simulator, detector and ortho (slow)."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from catalog.db import validate_catalog
from pipelines.map import build_site_catalog
from pipelines.qa import build_qa_report

SITE_TOML = """
[site]
name = "tiny"
kind = "synthetic"
seed = 1001
[site.sim]
size_m = 300.0
res_m = 0.25
nac_res_m = 0.5
dtm_res_m = 2.0
[site.sim.descent]
n_frames = 8
altitude_end_m = 120.0
[catalog]
tile_size_m = 200.0
[dask]
n_workers = 1
"""


@pytest.mark.slow
def test_synthetic_site_end_to_end(tmp_path: Path):
    toml = tmp_path / "tiny.toml"
    toml.write_text(SITE_TOML)
    summary = build_site_catalog(toml, tmp_path / "build")
    assert set(summary["stages"].values()) == {"ran"}
    assert validate_catalog(summary["catalog_dir"])["n_craters"] == summary["n_craters"] > 50
    assert summary["precision"] > 0.4 and summary["recall"] > 0.1
    report = build_qa_report(toml, tmp_path / "build")
    numbers = json.loads((report.parent / "numbers.json").read_text())
    assert numbers["craters"] == summary["n_craters"] and numbers["tiles"] == 4
