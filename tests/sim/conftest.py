"""Fixtures of the simulator tests: small deterministic terrains."""
from __future__ import annotations

import pytest

from sim.sfd import SizeFrequency
from sim.terrain import TerrainConfig, make_terrain


def _flat_config(size_m: float = 100.0, res_m: float = 0.2, **kw) -> TerrainConfig:
    """A terrain without background craters, boulders, roughness or albedo variation."""
    fields = {"sfd": SizeFrequency(n_ref_per_km2=1e-9), "roughness_m": 0.0, "albedo_variation": 0.0,
              "boulder_density_per_km2": 0.0, **kw}
    return TerrainConfig(size_m=size_m, res_m=res_m, **fields)


@pytest.fixture
def flat_config():
    """Factory of featureless TerrainConfigs: flat_config(size_m, res_m, **overrides)."""
    return _flat_config


@pytest.fixture
def flat_terrain():
    """100 m x 100 m flat terrain at 0.2 m/px (fresh copy per test)."""
    return make_terrain(_flat_config(), seed=0)


@pytest.fixture(scope="module")
def small_terrain():
    """200 m x 200 m cratered terrain at 0.5 m/px."""
    return make_terrain(TerrainConfig(size_m=200.0, res_m=0.5), seed=3)
