"""The design's information is the free fit's: at the same point its white bound equals
the one ``fits.free.fit_uncertainty`` computes with every table mode refined."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import ftbsysid
from ftbsysid.design.basis import anchored_setting
from ftbsysid.design.information import run_information, summed_information
from ftbsysid.fits.free import OutputErrorProblem, fit_uncertainty
from ftbsysid.fits.static import build_static_database
from ftbsysid.model.effects import NO_EFFECTS_ARRAY

from test_design_plan import truth_document


@pytest.mark.slow
def test_white_bound_matches_the_fit_machinery(small_campaign: Path) -> None:
    camp = ftbsysid.load_campaign(small_campaign)
    db = build_static_database(camp)
    setting, data, ics, shifts = anchored_setting(camp, db, truth_document(small_campaign))
    ng, K = len(setting.names), len(setting.modes)
    info = summed_information(ng, K, run_information(setting, data, ics, shifts, sandwich=False))
    mine = np.sqrt(np.diag(info.covariance())[:ng])
    prob = OutputErrorProblem(list(data), setting.tables, setting.theta, setting.vary, setting.outputs,
                              setting.modes, K, NO_EFFECTS_ARRAY, True)
    x = np.concatenate([setting.theta[setting.vary], ics.ravel(), np.zeros(K), shifts])
    steps = np.full(prob.n_x, 1e-6)
    steps[prob.i_z: prob.i_s] = 1e-3
    unc = fit_uncertainty(prob, x, steps, K, propagate_tables=False)
    theirs = np.sqrt(np.diag(unc.cov_white))
    assert np.all(np.isfinite(mine)) and np.all(mine > 0)
    np.testing.assert_allclose(mine, theirs, rtol=0.05)
    # and the table's share is real: with the table known every sigma is smaller
    held = np.sqrt(np.diag(np.linalg.inv(info.F[:ng, :ng])))
    assert np.all(held < mine)
