"""The gap refits' Jacobian: the free runs' columns of the globals, the effect fields and
the initial conditions from the compiled forward sensitivities unless an effect with a
history (a delay) is on, differences where it is."""

from __future__ import annotations

import numpy as np
import pytest

import ftbsysid
from ftbsysid.datasets import load_truth
from ftbsysid.gap.data import gap_data
from ftbsysid.gap.problem import GapProblem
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


#: Effects whose fields get exact (or, for the sensors, one-simulation) columns, with
#: values that move the null campaign's runs.
EXACT_CASES = [
    (None, None),
    ("sensor_lag", {"sensor_lag": 0.003}),
    ("accel_scale", {"accel_scale": 0.02}),
    ("coulomb_friction_gamma", {"coulomb_gamma": 0.004}),
    ("aero_hysteresis", {"hysteresis_phi": 0.5, "hysteresis_gamma": 0.5}),
    ("cancellation_gravity", {"dk_G": 0.01}),
    ("cancellation_inertia", {"dI_A": 1e-3}),
]


def _effect_problem(inputs, effect, values):
    """The base problem's globals, initial conditions and clock offsets, with the effect's
    fields varied at ``values`` (steps 1e-6 of each value: its forward difference then
    as accurate as the central differences it is checked against)."""
    data, tables, th = inputs
    base, x0, steps0 = _problem(inputs)
    prob = GapProblem(data, tables, th, effect, base.vary_names, effect_values=values)
    ev = [values[f] for f in prob.efields] if values else []
    x = np.concatenate([x0[:base.n_g], ev, x0[base.n_g:]])
    steps = np.concatenate([steps0[:base.n_g], [1e-6 * abs(v) for v in ev], steps0[base.n_g:]])
    return prob, x, steps


@pytest.mark.parametrize("effect, values", EXACT_CASES)
def test_exact_columns_match_central_differences(null_inputs, effect, values):
    """Some globals, every effect field and the first run's initial conditions against
    central differences of the residual with a step small enough for the discrete map's
    curvature not to matter (exact columns agree to ~1e-7 relative; a missing term of an
    effect's derivative is wrong by order 1)."""
    prob, x, steps = _effect_problem(null_inputs, effect, values)
    th, eff, ic = prob.split(x)
    J = np.zeros((prob.prob.y.size, prob.n_x))
    filled = prob._exact_free_columns(J, th, eff, ic, prob.shifts(x), steps)
    assert filled == frozenset(prob.efields)
    r0 = prob.residual(x)
    J = prob.jac(x, steps, r0)
    nfree = prob.prob.y.size
    cols = list(range(0, prob.n_g, 3)) + [prob.n_g + k for k in range(prob.n_e)]
    for j in cols + [prob.n_g + prob.n_e + k for k in range(4)]:
        h = 1e-3 * steps[j]
        xp, xm = x.copy(), x.copy()
        xp[j] += h
        xm[j] -= h
        c = (prob.residual(xp) - prob.residual(xm))[:nfree] / (2 * h)
        assert np.linalg.norm(c) > 0 or j < prob.n_g, j  # the fields do move the runs
        assert np.linalg.norm(J[:nfree, j] - c) <= 1e-4 * np.linalg.norm(c), j
    # a run's initial conditions touch only its own samples
    a = prob.prob.offsets[1] * prob.prob.no
    assert not np.any(J[a:nfree, prob.n_g + prob.n_e])


def test_effect_with_a_history_falls_back_to_differences(null_inputs):
    """A cancellation delay switched on: no exact column (the sensitivities do not model
    delays). At zero the other columns are exact and the delay's own column is still
    differenced, not left empty."""
    prob, x, steps = _effect_problem(null_inputs, "cancellation_delay", {"tau_c": 0.002})
    th, eff, ic = prob.split(x)
    J = np.zeros((prob.prob.y.size, prob.n_x))
    assert prob._exact_free_columns(J, th, eff, ic, prob.shifts(x), steps) is None
    assert not np.any(J)
    x[prob.n_g] = 0.0
    th, eff, ic = prob.split(x)
    assert prob._exact_free_columns(J, th, eff, ic, prob.shifts(x), steps) == frozenset()
    steps[prob.n_g] = 1e-4
    J = prob.jac(x, steps, prob.residual(x))
    assert np.linalg.norm(J[:prob.prob.y.size, prob.n_g]) > 0


def test_a_dead_time_on_constant_blowing_keeps_the_exact_columns(null_inputs):
    """A blowing dead time delays only the blowing input, and the null campaign's free
    runs blow at a constant C_mu: the dead time changes nothing in them, so every
    column is exact: the dead time's own is zero, as its central differences are, and
    the others agree with central differences of the residual simulated with the dead
    time on (the delayed-input path of the simulator). With one run's blowing stepped
    the dead time acts, and the columns fall back to differences."""
    from dataclasses import replace

    from ftbsysid.gap.data import GapData

    data, tables, th = null_inputs
    assert all(np.all(d.cmu == d.cmu[0]) for d in data.free)
    prob, x, steps = _effect_problem(null_inputs, "blowing_dead_time", {"T_d": 0.02})
    steps[prob.n_g] = 1e-4
    th_, eff, ic = prob.split(x)
    J = np.zeros((prob.prob.y.size, prob.n_x))
    assert prob._exact_free_columns(J, th_, eff, ic, prob.shifts(x), steps) == frozenset({"T_d"})
    nfree = prob.prob.y.size
    c = (prob.residual(x + steps[prob.n_g] * np.eye(x.size)[prob.n_g])
         - prob.residual(x - steps[prob.n_g] * np.eye(x.size)[prob.n_g]))[:nfree]
    assert not np.any(J[:, prob.n_g]) and not np.any(c)
    for j in list(range(0, prob.n_g, 3)) + [prob.n_g + prob.n_e + k for k in range(4)]:
        h = 1e-3 * steps[j]
        e = h * np.eye(x.size)[j]
        cd = (prob.residual(x + e) - prob.residual(x - e))[:nfree] / (2 * h)
        assert np.linalg.norm(J[:, j] - cd) <= 1e-4 * np.linalg.norm(cd), j
    d0 = data.free[0]
    stepped = replace(d0, cmu=np.where(d0.t > d0.t[d0.t.size // 2], d0.cmu + 0.01, d0.cmu))
    blown = GapData((stepped, *data.free[1:]), data.step, data.free_noise)
    prob2 = GapProblem(blown, tables, th, "blowing_dead_time", prob.vary_names, effect_values={"T_d": 0.02})
    assert prob2._exact_free_columns(np.zeros_like(J), th_, eff, ic, prob.shifts(x), steps) is None
