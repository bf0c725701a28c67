"""The free fit continues a solve that spends its budget inside the bounds.

Stress-family tunnel-day campaign of seed 111, the chain a user has (static database from
its own holds, blowing lags from its own step runs, all six free runs, the blown one
among them). Its fit takes about 225 Jacobians in all. Each solve stopped at its budget of
100 residual evaluations, the fit unconverged 76 cost units above the minimum, with D_pd
and tau_gamma 2-2.4 sigma from where the minimum puts them. The reference is the same fit
with four times the budget: the minimum, whatever its distance from the truth.
"""

from __future__ import annotations

import warnings

import pytest

from ftbsysid.datasets import CampaignSpec, make_campaign
from ftbsysid.datasets.presets import OFF_PAPER_MODEL
from ftbsysid.fits.free import FreeFit
from ftbsysid.fits.free.solve import MAX_NFEV
from ftbsysid.fits.static import build_static_database
from ftbsysid.fits.step import StepFit
from ftbsysid.ingest import load_campaign
from ftbsysid.model.params import FREE_FIT_NAMES

pytestmark = pytest.mark.slow


def test_a_fit_continued_past_its_budget_reaches_the_minimum_of_a_long_valley(tmp_path):
    spec = CampaignSpec().updated({"model": OFF_PAPER_MODEL}).chosen(family="stress", plan_preset="tunnel-day")
    make_campaign(tmp_path, seed=111, spec=spec, truth_series=False)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        camp = load_campaign(tmp_path)
        db = build_static_database(camp)
        lags = StepFit().fit(camp.step)
        fit = FreeFit(divergence=False).fit(camp, db, blowing=lags).result
        ref = FreeFit(divergence=False, max_nfev=4 * MAX_NFEV).fit(camp, db, blowing=lags).result
    assert fit.fit.converged
    # the cost is half a chi-square in noise units: 5 is far below the 76 of a short fit
    assert abs(fit.fit.cost - ref.fit.cost) < 5.0
    for n in FREE_FIT_NAMES:
        e, r = fit.parameters[n], ref.parameters[n]
        assert abs(e.value - r.value) < 0.1 * r.stderr, n
