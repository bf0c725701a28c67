"""The gap refits' Jacobian: the free runs' columns of the globals and the initial
conditions from the compiled forward sensitivities where the model has no effect on,
differences where it has one."""

from __future__ import annotations

import numpy as np
import pytest

import ftbsysid
from ftbsysid.datasets import load_truth
from ftbsysid.gap.data import gap_data
from ftbsysid.gap.refit import RefitResult, linearisation
from ftbsysid.model.params import pack_params


@pytest.fixture(scope="module")
def null_inputs(null_campaign):
    camp = ftbsysid.load_campaign(null_campaign)
    truth = load_truth(null_campaign)
    return gap_data(camp), truth.tables(), pack_params(truth.spec.model)


def _problem(inputs, effect_values=None):
    data, tables, th = inputs
    fit = RefitResult(None, th, {}, {d.run_id: d.x0 for d in data.free}, 0.0, 0, 0, np.zeros((0, 0)), True, 0,
                      {d.run_id: 2e-4 for d in data.free})
    return linearisation(data, tables, fit, effect_values)


@pytest.mark.parametrize("sensors", [None, {"accel_scale": 0.02, "sensor_lag": 0.003}])
def test_exact_columns_match_central_differences(null_inputs, sensors):
    prob, x, steps = _problem(null_inputs, sensors)
    th, eff, ic = prob.split(x)
    J = np.zeros((prob.prob.y.size, prob.n_x))
    assert prob._exact_free_columns(J, th, eff, ic, prob.shifts(x))
    r0 = prob.residual(x)
    J = prob.jac(x, steps, r0)
    nfree = prob.prob.y.size
    # some globals and the first run's initial conditions, against central differences
    # with a step small enough for the discrete map's curvature not to matter
    for j in list(range(0, prob.n_g, 3)) + [prob.n_g + k for k in range(4)]:
        h = 1e-3 * steps[j]
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        c = (prob.residual(xp) - prob.residual(xm))[:nfree] / (2 * h)
        assert np.linalg.norm(J[:nfree, j] - c) <= 1e-4 * np.linalg.norm(c), j
    # a run's initial conditions touch only its own samples
    a = prob.prob.offsets[1] * prob.prob.no
    assert not np.any(J[a:nfree, prob.n_g])


def test_dynamic_effect_falls_back_to_differences(null_inputs):
    prob, x, steps = _problem(null_inputs, {"coulomb_gamma": 0.004})
    th, eff, ic = prob.split(x)
    J = np.zeros((prob.prob.y.size, prob.n_x))
    assert not prob._exact_free_columns(J, th, eff, ic, prob.shifts(x))
    assert not np.any(J)
