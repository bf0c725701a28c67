"""A better base fit found on a candidate's path: a candidate whose start path finds a
better basin of the base model than the base's own fit would "win" by that basin, not
by its effect, so that basin becomes the base."""

from __future__ import annotations

import dataclasses

import pytest

import ftbsysid
from ftbsysid.datasets import load_truth
from ftbsysid.gap.basefit import better_base
from ftbsysid.gap.data import gap_data
from ftbsysid.gap.refit import refit, residuals_by_run
from ftbsysid.model.params import PACKED_NAMES, pack_params

TAU = PACKED_NAMES.index("tau_phi")


@pytest.fixture(scope="module")
def null_data(null_campaign):
    camp = ftbsysid.load_campaign(null_campaign)
    truth = load_truth(null_campaign)
    return gap_data(camp), truth.tables(), pack_params(truth.spec.model)


def test_a_better_basin_found_by_a_candidate_becomes_the_base(null_data, monkeypatch):
    """A base fit stopped after one iteration from tau_phi 40 % off, and a candidate's
    fit of an effect that came out nil from the converged point: the candidate's path,
    with the effect removed, is the better base (refitted, chi-square lower by more
    than the margin); from the converged base there is nothing better to find."""
    data, tables, theta = null_data
    off = theta.copy()
    off[TAU] *= 1.4
    import ftbsysid.gap.lm as lm

    with monkeypatch.context() as m:
        m.setattr(lm, "EXTEND", 1)  # one iteration and no more (the budget's extension off)
        short = refit(data, tables, off, None, max_nfev=1)
    good = refit(data, tables, theta, None, max_nfev=20)
    assert short.chi2 > good.chi2 + 100
    nil = dataclasses.replace(good, effect="coulomb_friction_gamma", values={"coulomb_gamma": 0.0})
    res = residuals_by_run(data, tables, short)
    better = better_base(data, tables, short, res, {"coulomb_friction_gamma": nil}, 10.0, 20)
    assert better is not None and better.effect is None
    assert better.chi2 < short.chi2 - 10.0
    assert better.chi2 == pytest.approx(good.chi2, abs=20.0)
    assert better_base(data, tables, good, residuals_by_run(data, tables, good),
                       {"coulomb_friction_gamma": nil}, 10.0, 20) is None
