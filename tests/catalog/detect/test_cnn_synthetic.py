"""Synthetic training images: rendered once per seed, cached, the same in one process or several."""
from __future__ import annotations

import numpy as np

from catalog.detect.cnn.synthetic import SynthConfig, load_synthetic

SMALL = SynthConfig(image_px=96)


def test_images_rendered_in_worker_processes_equal_those_rendered_here(tmp_path):
    serial = load_synthetic([3, 4], tmp_path / "serial", SMALL)
    parallel = load_synthetic([3, 4], tmp_path / "parallel", SMALL, workers=2)
    assert [s.name for s in parallel] == ["sim_3", "sim_4"]
    for a, b in zip(serial, parallel):
        assert np.array_equal(a.image, b.image) and np.array_equal(a.craters, b.craters)
        assert np.array_equal(a.ignored, b.ignored)


def test_cached_images_are_read_back_not_rendered_again(tmp_path):
    first = load_synthetic([7], tmp_path, SMALL)
    (cached,) = tmp_path.glob("sim_*_7.npz")
    stamp = cached.stat().st_mtime_ns
    again = load_synthetic([7], tmp_path, SMALL, workers=2)
    assert cached.stat().st_mtime_ns == stamp
    assert np.array_equal(first[0].image, again[0].image)
