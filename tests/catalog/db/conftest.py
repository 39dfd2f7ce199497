"""Fixtures: a small synthetic crater table and its written catalog."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from catalog.crs import site_crs
from catalog.db import write_catalog

SITE_LON, SITE_LAT = 177.6, -45.5
EXTENT = (-500.0, -500.0, 500.0, 500.0)


def random_craters(n: int, seed: int, half_size_m: float = 499.0) -> pd.DataFrame:
    """``n`` craters uniformly over a square of side 2 * half_size_m around the origin."""
    rng = np.random.default_rng(seed)
    return pd.DataFrame({
        "x_m": rng.uniform(-half_size_m, half_size_m, n),
        "y_m": rng.uniform(-half_size_m, half_size_m, n),
        "diameter_m": rng.uniform(2.0, 60.0, n),
        "depth_m": rng.uniform(0.2, 8.0, n),
        "confidence": rng.uniform(0.3, 1.0, n),
        "detector": rng.choice(["cnn", "classical"], n),
        "source": "nac_test",
    })


@pytest.fixture(scope="session")
def make_craters():
    """The random crater table factory ``(n, seed, half_size_m=499) -> DataFrame``."""
    return random_craters


@pytest.fixture(scope="session")
def crs():
    return site_crs(SITE_LON, SITE_LAT)


@pytest.fixture(scope="session")
def craters() -> pd.DataFrame:
    return random_craters(2000, seed=0)


@pytest.fixture()
def catalog_dir(tmp_path: Path, craters: pd.DataFrame, crs) -> Path:
    out = tmp_path / "catalog"
    write_catalog(craters, out, crs, extent_m=EXTENT)
    return out
