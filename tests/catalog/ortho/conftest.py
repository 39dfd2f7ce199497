"""Fixtures of the ortho tests: one small synthetic descent with known truth, and its pipeline run."""
from __future__ import annotations

from pathlib import Path

import pytest
from ortho_scene import SceneConfig, make_scene

from catalog.ortho import OrthoConfig, build_ortho
from catalog.ortho.config import FeatureConfig, GeoregisterConfig

SMALL = SceneConfig(size_m=200.0, n_frames=6, alt_top_m=160.0, alt_bottom_m=60.0, image_px=320)
# fewer features than the 1024 px defaults: the test frames are small
FAST = OrthoConfig(features=FeatureConfig(max_num_features=2000),
                   georegister=GeoregisterConfig(orbital_max_features=8000))


@pytest.fixture(scope="session")
def scene(tmp_path_factory) -> tuple[Path, dict]:
    """(site directory, truth) of a 6-frame synthetic descent (seed 3)."""
    root = tmp_path_factory.mktemp("ortho_scene")
    return root, make_scene(root, seed=3, cfg=SMALL)


@pytest.fixture(scope="session")
def built(scene, tmp_path_factory) -> tuple[Path, dict]:
    """(output directory, report) of build_ortho on the synthetic scene."""
    root, _ = scene
    out = tmp_path_factory.mktemp("ortho_out")
    report = build_ortho(root / "descent", root / "orbital" / "nac.tif", root / "orbital" / "dtm.tif", out,
                         FAST)
    return out, report
