"""catalog.db.sfd: cumulative SFD, R-plot and the power-law fit on samples of known slope."""
from __future__ import annotations

import numpy as np
import pytest

from catalog.db.sfd import cumulative_sfd, fit_power_law, r_plot, rollover_diameter, sqrt2_bins


def _pareto(n: int, slope: float, d_min: float, seed: int) -> np.ndarray:
    """Diameters whose cumulative SFD is N(>D) ~ D^slope above d_min."""
    return d_min * np.random.default_rng(seed).uniform(size=n) ** (1.0 / slope)


@pytest.mark.parametrize("slope", [-2.0, -3.0])
def test_fit_recovers_the_slope(slope):
    d = _pareto(4000, slope, 2.0, seed=11)
    fit = fit_power_law(d, 1.0, 2.0)
    assert abs(fit.slope - slope) < 3 * fit.slope_sigma
    assert fit.cumulative(np.array([2.0]))[0] == pytest.approx(4000, rel=1e-9)


def test_cumulative_and_r_plot():
    d = _pareto(20000, -2.0, 1.0, seed=5)
    dd, n = cumulative_sfd(d, 2.0)
    assert n[-1] == pytest.approx(10000) and dd[0] == d.max()
    centre, r, err = r_plot(d, 2.0, sqrt2_bins(1.0, 16.0))
    # a D^-2 cumulative SFD is flat in the R-plot
    assert np.nanmax(r[:6]) / np.nanmin(r[:6]) < 1.3 and np.all(err[:6] < r[:6])
    with pytest.raises(ValueError, match="area_km2"):
        cumulative_sfd(d, 0.0)


def test_rollover_and_fit_errors():
    d = np.r_[_pareto(2000, -2.5, 4.0, seed=1), np.random.default_rng(2).uniform(1.0, 4.0, 200)]
    assert rollover_diameter(d) == pytest.approx(4.0)
    with pytest.raises(ValueError, match="need >= 2"):
        fit_power_law(np.array([1.0]), 1.0, 0.5)
