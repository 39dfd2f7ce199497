"""Small deterministic scenes shared by the detector tests (independent eval_terrain generator)."""
from __future__ import annotations

import pytest

from catalog.detect.eval_terrain import EvalTerrain, EvalTerrainConfig, make_eval_terrain

#: a 512 px tile (0.5 m/px) with a few hundred craters; tuning seeds (0-9) only
SMALL = EvalTerrainConfig(size_px=512, d_max_px=80.0)


@pytest.fixture(scope="session")
def small_tile() -> EvalTerrain:
    """One 512 x 512 evaluation tile, seed 3."""
    return make_eval_terrain(SMALL, seed=3)
