"""The seed paper's datasets: argument checks (fast) and a small regeneration (slow)."""
from __future__ import annotations

import pandas as pd
import pytest

from sim.datasets import StereoCraterSpec, write_datasets


def test_stereo_grid_has_the_papers_size():
    spec = StereoCraterSpec()
    n = len(spec.diameters_m) * len(spec.approach_deg) * len(spec.rim_distances_m) * len(spec.sun_incidences_deg)
    assert n == 1792
    assert min(spec.rim_distances_m) == 5.0 and max(spec.rim_distances_m) == 20.0
    assert max(spec.sun_incidences_deg) == 80.0


@pytest.mark.parametrize("kwargs, word", [({"which": ("stereo", "moon")}, "--which"), ({"limit": 0}, "--limit")])
def test_bad_arguments(tmp_path, kwargs, word):
    with pytest.raises(ValueError, match=word):
        write_datasets(tmp_path, **kwargs)
    assert not any(tmp_path.iterdir())


@pytest.mark.slow
def test_small_regeneration(tmp_path):
    write_datasets(tmp_path, which=("stereo", "apollo"), limit=2, seed=0)
    index = pd.read_parquet(tmp_path / "stereo" / "index.parquet")
    assert len(index) == 2 and (tmp_path / "stereo" / index.left[0]).is_file()
    poses = pd.read_parquet(tmp_path / "apollo" / "poses.parquet")
    assert len(poses) == 2
    assert (tmp_path / "apollo" / "lidar" / "scan_0001.npz").is_file()
    assert (tmp_path / "apollo" / "stereo" / "right_0001.png").is_file()
    craters = pd.read_parquet(tmp_path / "apollo" / "truth" / "craters.parquet")
    assert (craters.age == 0.0).sum() == 2                        # the two placed craters
