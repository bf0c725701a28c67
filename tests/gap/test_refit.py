"""The refit's anchor: the prior the cross-validation's fold refits carry at the full fit.

Unanchored, a fold refit on half the runs drifts along the directions its training runs
do not determine and predicts the withheld runs badly."""

from __future__ import annotations

import numpy as np
import pytest

import ftbsysid
from ftbsysid.datasets import load_truth
from ftbsysid.gap.data import gap_data
from ftbsysid.gap.refit import refit, residuals_by_run
from ftbsysid.model.params import PACKED_NAMES, pack_params

TAU = PACKED_NAMES.index("tau_phi")


@pytest.fixture(scope="module")
def null_data(null_campaign):
    camp = ftbsysid.load_campaign(null_campaign)
    truth = load_truth(null_campaign)
    return gap_data(camp), truth.tables(), pack_params(truth.spec.model)


@pytest.mark.slow
def test_anchor_holds_where_asked_and_yields_to_the_data(null_data):
    """A prior N(mu, s) on tau_phi: with s a thousandth of the data's own standard error
    the refit stays within 3 s of mu (the data's pull moves it by about s^2 / se^2 of
    the distance); with s a thousand times the standard error the data win and tau_phi
    returns to the truth within 3 of its standard errors. The anchor's rows are not in
    ``chi2``."""
    data, tables, theta = null_data
    free = refit(data, tables, theta, None, max_nfev=20)
    se = float(np.sqrt(free.cov_model[free.model_names.index("tau_phi"), free.model_names.index("tau_phi")]))
    assert 0 < se < 0.1 * theta[TAU]
    mu = 1.3 * theta[TAU]
    tight = refit(data, tables, theta, None, max_nfev=20, anchor={"tau_phi": (mu, 1e-3 * se)})
    assert abs(tight.theta[TAU] - mu) < 3e-3 * se
    chi_data = sum(float(np.sum(v ** 2)) for v in residuals_by_run(data, tables, tight).values())
    clock = sum((tight.shifts.get(d.run_id, 0.0) / d.clock_sigma) ** 2 for d in data.free)  # its prior's rows
    assert tight.chi2 == pytest.approx(chi_data + clock, rel=1e-6)
    loose = refit(data, tables, theta, None, max_nfev=20, anchor={"tau_phi": (mu, 1e3 * se)})
    assert abs(loose.theta[TAU] - theta[TAU]) < 3 * se
    # the fold anchor of a fit: its values, inflate x its standard errors
    a = free.anchor(3.0)
    assert a["tau_phi"] == pytest.approx((free.theta[TAU], 3.0 * se))
    assert set(a) == set(free.model_names)
    assert free.anchor(0.0) == {}
