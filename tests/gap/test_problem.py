"""The gap refits' Jacobian: the free runs' columns of the globals and the initial
conditions from the compiled forward sensitivities where the model has no effect on,
differences where it has one."""

from __future__ import annotations

import numpy as np

import ftbsysid
from ftbsysid.datasets import load_truth
from ftbsysid.gap.data import gap_data
from ftbsysid.gap.problem import GapProblem
from ftbsysid.gap.refit import RefitResult, linearisation
from ftbsysid.model.params import pack_params


def _problem(folder, effect_values=None):
    camp = ftbsysid.load_campaign(folder)
    truth = load_truth(folder)
    data, tables, th = gap_data(camp), truth.tables(), pack_params(truth.spec.model)
    fit = RefitResult(None, th, {}, {d.run_id: d.x0 for d in data.free}, 0.0, 0, 0, np.zeros((0, 0)), True, 0,
                      {d.run_id: 2e-4 for d in data.free})
    return linearisation(data, tables, fit, effect_values)


def test_exact_columns_match_central_differences(null_campaign):
    prob, x, steps = _problem(null_campaign)
    r0 = prob.residual(x)
    J = prob.jac(x, steps, r0)
    nfree = prob.prob.y.size
    # the globals and the first run's initial conditions, against central differences
    # with a step small enough for the discrete map's curvature not to matter
    for j in list(range(prob.n_g)) + [prob.n_g + k for k in range(4)]:
        h = 1e-3 * steps[j]
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        c = (prob.residual(xp) - prob.residual(xm))[:nfree] / (2 * h)
        assert np.linalg.norm(J[:nfree, j] - c) <= 1e-4 * np.linalg.norm(c), j
    # a run's initial conditions touch only its own samples
    a = prob.prob.offsets[1] * prob.prob.no
    assert not np.any(J[a:nfree, prob.n_g])


def test_effect_on_falls_back_to_differences(null_campaign):
    prob, x, steps = _problem(null_campaign, {"coulomb_gamma": 0.004})
    th, eff, ic = prob.split(x)
    J = np.zeros((prob.prob.y.size, prob.n_x))
    assert not prob._exact_free_columns(J, th, eff, ic, prob.shifts(x))
    assert not np.any(J)
    sensed, x2, _s = _problem(null_campaign, {"accel_scale": 0.02})
    th, eff, ic = sensed.split(x2)
    assert not sensed._exact_free_columns(J, th, eff, ic, sensed.shifts(x2))
