"""Robbins CSV and craterstats .scc exports, through the CLI, read back by craterstats."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import scipy.integrate

from catalog.__main__ import main


@pytest.fixture(scope="module")
def craterstats():
    """craterstats 3.x imports scipy.integrate.simps, removed in SciPy 1.14; alias it to simpson."""
    if not hasattr(scipy.integrate, "simps"):
        scipy.integrate.simps = scipy.integrate.simpson
    return pytest.importorskip("craterstats")


def test_robbins_csv(catalog_dir, craters, tmp_path):
    out = tmp_path / "robbins.csv"
    assert main(["export", "robbins", str(catalog_dir), str(out)]) == 0
    frame = pd.read_csv(out)
    assert list(frame.columns[:6]) == ["CRATER_ID", "LAT_CIRC_IMG", "LON_CIRC_IMG", "DIAM_CIRC_IMG",
                                       "DIAM_CIRC_SD_IMG", "DEPTH_RIMFLOOR_TOPOG"]
    assert len(frame) == len(craters)
    np.testing.assert_allclose(np.sort(frame.DIAM_CIRC_IMG), np.sort(craters.diameter_m) / 1000.0, atol=1e-6)
    assert frame.LON_CIRC_IMG.between(177.0, 178.2).all() and frame.LAT_CIRC_IMG.between(-46.0, -45.0).all()


def test_scc_parses_in_craterstats(catalog_dir, craters, tmp_path, craterstats):
    out = tmp_path / "area.scc"
    bbox = [-400.0, -300.0, 400.0, 300.0]
    assert main(["export", "scc", str(catalog_dir), str(out), "--bbox", *map(str, bbox)]) == 0
    count = craterstats.Cratercount(str(out))
    inside = craters[craters.x_m.between(-400, 400) & craters.y_m.between(-300, 300)]
    assert count.area == pytest.approx(0.48)
    assert len(count.diam) == len(inside)
    np.testing.assert_allclose(count.diam, np.sort(inside.diameter_m) / 1000.0, rtol=1e-6)


def test_scc_without_bbox_is_a_one_line_error(catalog_dir, tmp_path, capsys):
    assert main(["export", "scc", str(catalog_dir), str(tmp_path / "x.scc")]) == 2
    assert "--bbox" in capsys.readouterr().err


def test_read_scc_reads_the_real_counts(shared_data):
    from catalog.db.exports import read_scc

    area, diam = read_scc(shared_data / "crater_counts" / "CE-6 8-km vicinity.scc")
    assert area == pytest.approx(52.5, rel=0.05)
    assert len(diam) == 799 and 0.02 < diam.min() < diam.max() < 0.6
