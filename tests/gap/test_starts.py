"""Where the candidate refits start: the scan grid over the effect's range and the scanned
start that finds a large effect a local refit from the typical value would miss."""

from __future__ import annotations

import numpy as np
import pytest

import ftbsysid
from ftbsysid.datasets import load_truth
from ftbsysid.gap.data import gap_data
from ftbsysid.gap.refit import refit
from ftbsysid.gap.starts import EFFECT_BOUNDS, scan_grid, scan_start
from ftbsysid.model.effects import EFFECTS
from ftbsysid.model.params import pack_params


@pytest.mark.parametrize("name", [n for n in EFFECTS if n != "accel_scale"])
def test_scan_grid_spans_twice_the_realistic_range(name):
    """The scan must reach beyond the registry's range (data may hold a larger effect
    than expected) and contain the base (0), within the refit's bounds."""
    grid = scan_grid(name)
    for f, lo, hi in EFFECTS[name].ranges:
        vals = np.array([g[f] for g in grid])
        b_lo, b_hi = EFFECT_BOUNDS[f]
        assert np.all((vals >= b_lo) & (vals <= b_hi))
        if f == "blowing_wn":
            # uniform in the time scale 1/wn up to twice the slowest realistic response
            assert vals.min() == pytest.approx(max(lo / 2.0, b_lo))
            ts = np.sort(1.0 / vals)
            assert np.allclose(np.diff(ts), ts[0])  # evenly spaced from 0, 0 (off) excluded
            continue
        assert 0.0 in vals
        assert vals.max() == pytest.approx(min(2.0 * hi, b_hi))
        if lo < 0:
            assert vals.min() == pytest.approx(max(2.0 * lo, b_lo))
    if len(EFFECTS[name].ranges) == 2:
        assert len({tuple(g.values()) for g in grid}) == len(grid) >= 25  # the product grid


def test_scan_start_finds_a_large_coulomb_torque(big_coulomb_campaign):
    """A Coulomb torque of 0.016 N m in the gamma bearing (3.2 typical values, 0.8 of the
    realistic range's top): the scan, with the base held at the true parameters, must
    pick the grid point next to it (grid step 0.005 N m), and the refit from there must
    land on it (the true model's chi-square is about the number of samples)."""
    folder = big_coulomb_campaign
    camp = ftbsysid.load_campaign(folder)
    truth = load_truth(folder)
    data = gap_data(camp)
    theta = pack_params(truth.spec.model)
    best, chi2 = scan_start(data, truth.tables(), theta, "coulomb_friction_gamma")
    assert abs(best["coulomb_gamma"] - 0.016) <= 0.0026, best
    zero, _ = scan_start(data, truth.tables(), theta, "coulomb_friction_gamma", n=1)  # the grid {0}
    assert zero == {"coulomb_gamma": 0.0}
    fit = refit(data, truth.tables(), theta, "coulomb_friction_gamma", start=best, max_nfev=20)
    assert abs(fit.values["coulomb_gamma"] - 0.016) < 0.0015, fit.values
    assert fit.chi2 < 1.5 * fit.n, (fit.chi2, fit.n)


def test_projection_starts_clip_to_the_bounds_and_mirror_only_signed_fields():
    from ftbsysid.gap.starts import projection_starts

    # a one-sided torque: the step as is, no mirror (a negative torque is not physical)
    assert projection_starts("coulomb_friction_roll", {"coulomb_roll": 4e-4}) == (
        ("gauss_newton", {"coulomb_roll": 4e-4}),)
    # ... clipped to its bound; a step out of its range is no start
    assert projection_starts("coulomb_friction_roll", {"coulomb_roll": 0.2}) == (
        ("gauss_newton", {"coulomb_roll": EFFECT_BOUNDS["coulomb_roll"][1]}),)
    assert projection_starts("coulomb_friction_roll", {"coulomb_roll": -4e-4}) == ()
    assert projection_starts("coulomb_friction_roll", {"coulomb_roll": float("nan")}) == ()
    assert projection_starts("coulomb_friction_roll", {}) == ()
    # a signed field: the step and its mirror
    assert projection_starts("cancellation_gravity", {"dk_G": 0.01}) == (
        ("gauss_newton", {"dk_G": 0.01}), ("gauss_newton_mirror", {"dk_G": -0.01}))
    # two signed fields are mirrored together, each clipped on its own
    (l1, s1), (l2, s2) = projection_starts("blowing_dependent_damping", {"dC_pd_dcmu": 0.01, "dD_gd_dcmu": -3.0})
    assert (l1, l2) == ("gauss_newton", "gauss_newton_mirror")
    assert s1 == {"dC_pd_dcmu": 0.01, "dD_gd_dcmu": -2.0} and s2 == {"dC_pd_dcmu": -0.01, "dD_gd_dcmu": 2.0}
    # a second-order response: its wn within bounds, an infinite wn (the step found no
    # response) is no start
    assert projection_starts("blowing_second_order", {"blowing_wn": 1e4}) == ()
    assert projection_starts("blowing_second_order", {"blowing_wn": float("inf")}) == ()
    assert projection_starts("blowing_second_order", {"blowing_wn": 80.0}) == (
        ("gauss_newton", {"blowing_wn": 80.0}),)
