"""CraterMap: spatial queries, validation, the parquet loader's delegation."""
import sys
import types

import numpy as np
import pytest

from onboard import CraterMap


@pytest.fixture
def cmap():
    rng = np.random.default_rng(1)
    return CraterMap(rng.uniform(-100, 100, 500), rng.uniform(-100, 100, 500), rng.uniform(1, 20, 500))


def test_query_radius_matches_brute_force(cmap):
    idx = cmap.query_radius(10.0, -5.0, 25.0)
    brute = np.nonzero(np.hypot(cmap.x - 10.0, cmap.y + 5.0) <= 25.0)[0]
    assert np.array_equal(idx, brute) and len(idx) > 5


def test_query_bbox_matches_brute_force(cmap):
    idx = cmap.query_bbox(-50.0, 0.0, 20.0, 80.0)
    brute = np.nonzero((cmap.x >= -50) & (cmap.x <= 20) & (cmap.y >= 0) & (cmap.y <= 80))[0]
    assert np.array_equal(idx, brute)
    with pytest.raises(ValueError, match="bbox"):
        cmap.query_bbox(1.0, 0.0, 0.0, 1.0)


def test_defaults_len_and_empty_map(cmap):
    assert len(cmap) == 500
    assert np.array_equal(cmap.ids, np.arange(500)) and np.all(np.isnan(cmap.depth)) and np.all(cmap.sigma == 0)
    empty = CraterMap([], [], [])
    assert len(empty) == 0 and len(empty.query_radius(0, 0, 10)) == 0


@pytest.mark.parametrize("kwargs, match", [
    (dict(x=[0, 1], y=[0], diameter=[1, 1]), "y"),
    (dict(x=[0, np.nan], y=[0, 1], diameter=[1, 1]), "x"),
    (dict(x=[0, 1], y=[0, 1], diameter=[1, -1]), "diameter"),
])
def test_bad_input(kwargs, match):
    with pytest.raises(ValueError, match=match):
        CraterMap(**kwargs)


def test_from_parquet_delegates_to_tiles(monkeypatch):
    calls = []

    def read_craters(catalog_dir, bbox):
        calls.append((catalog_dir, bbox))
        return {"x": np.array([1.0]), "y": np.array([2.0]), "diameter": np.array([3.0]), "depth": np.array([0.5]),
                "sigma": np.array([0.2]), "ids": np.array([42])}

    fake = types.ModuleType("onboard.tiles")
    fake.read_craters = read_craters
    monkeypatch.setitem(sys.modules, "onboard.tiles", fake)
    import onboard
    monkeypatch.setattr(onboard, "tiles", fake, raising=False)
    m = CraterMap.from_parquet("cat", bbox=(0, 0, 5, 5))
    assert calls == [("cat", (0, 0, 5, 5))]
    assert (m.x[0], m.y[0], m.diameter[0], m.depth[0], m.sigma[0], m.ids[0]) == (1.0, 2.0, 3.0, 0.5, 0.2, 42)
